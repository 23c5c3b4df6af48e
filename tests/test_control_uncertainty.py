"""The uncertainty scheduler: the spread of K samples on known distributions, its calibration, its faults, and the
samples of a real (tiny) policy drawn without touching the policy's own noise."""

import re

import numpy as np
import pytest

from tempovla.control.schedulers import ChunkContext, make_scheduler
from tempovla.control.uncertainty import UncertaintyScheduler, chunk_spread

H, D = 10, 7


def spread_samples(c, k=2, seed=0):
    """k samples whose translations are +c / -c in every dimension (spread exactly c), the other dimensions noise."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(k, H, D))
    signs = np.where(np.arange(k) % 2 == 0, 1.0, -1.0)
    x[:, :, :3] = c * signs[:, None, None]
    return x


def test_identical_samples_have_no_spread_and_a_known_gaussian_its_std():
    rng = np.random.default_rng(0)
    one = rng.normal(size=(H, D))
    assert chunk_spread(np.stack([one] * 4)) == 0.0
    # samples drawn from a normal distribution of std 0.3 around any mean: the spread is that std
    many = rng.normal(loc=one, scale=0.3, size=(20000, H, D))
    assert chunk_spread(many) == pytest.approx(0.3, rel=0.01)
    # anisotropic: the root mean square of the per-dimension stds, sqrt((0.1^2 + 0.2^2 + 0.2^2) / 3) = 0.1732
    aniso = rng.normal(size=(20000, H, D)) * np.array([0.1, 0.2, 0.2, 5.0, 5.0, 5.0, 5.0])
    assert chunk_spread(aniso) == pytest.approx(np.sqrt(0.09 / 3), rel=0.01)


def test_the_spread_exactly():
    # two samples 2c apart in x only: std c in x, 0 in y and z, so c / sqrt(3) at every step
    a = np.zeros((2, H, D))
    a[0, :, 0], a[1, :, 0] = 0.5, -0.5
    assert chunk_spread(a) == pytest.approx(0.5 / np.sqrt(3), rel=1e-12)
    assert chunk_spread(a, dims=(0,)) == pytest.approx(0.5, rel=1e-12)
    assert chunk_spread(a, scale=2.0) == pytest.approx(0.25 / np.sqrt(3), rel=1e-12)  # drawn at 2x: per 1x step
    # the mean over the steps: disagreement on half of them counts half
    a[:, H // 2 :, 0] = 0.0
    assert chunk_spread(a, dims=(0,)) == pytest.approx(0.25, rel=1e-12)
    # rotation and gripper disagreement does not count
    assert chunk_spread(spread_samples(0.2, k=4)) == pytest.approx(0.2, rel=1e-12)
    for bad, message in [
        (np.zeros((1, H, D)), "expected \\(k >= 2, H, D\\)"),
        (np.zeros((4, D)), "expected \\(k >= 2, H, D\\)"),
        (np.zeros((4, H, 2)), "samples have 2 action dimensions"),
        (np.full((4, H, D), np.nan), "not finite"),
    ]:
        with pytest.raises(ValueError, match=message):
            chunk_spread(bad)


class SampledPolicy:
    """A chunk policy that offers ``sample_chunks``: k samples of known spread, one value per call in turn."""

    def __init__(self, spreads, speed_range=(0.5, 2.0), fail_at=()):
        self.spreads = list(spreads)
        self.speed_range = speed_range
        self.fail_at = fail_at
        self.asked = []

    def __call__(self, obs, instruction, speed):  # pragma: no cover - the rollout's call, not used here
        return np.zeros((H, D))

    def sample_chunks(self, obs, instruction, speed, k):
        self.asked.append((speed, k))
        i = len(self.asked) - 1
        if i in self.fail_at:
            raise RuntimeError("model on fire")
        value = self.spreads[i]
        if value == "nan":
            return np.full((k, H, D), np.nan)
        return spread_samples(value, k=k, seed=i)


def ask(scheduler, n):
    return [scheduler.speed(ChunkContext(5 * i, i, {}, "x", ())) for i in range(n)]


SPREADS = [0.2, 0.4, 0.3, 0.1, 0.5, 0.3, 0.35]


def test_running_quantiles_fast_where_the_samples_agree_slow_where_they_do_not():
    unc = UncertaintyScheduler()
    policy = SampledPolicy(SPREADS)
    unc.reset()
    unc.bind(policy)
    speeds = ask(unc, len(SPREADS))
    # 3 warm-up chunks at medium; then against the spreads before: 0.1 <= median 0.3 (fast), 0.5 >= the 80% quantile
    # 0.34 of [0.1, 0.2, 0.3, 0.4] (slow), 0.3 <= median 0.3 (fast), 0.35 between 0.3 and 0.4 (medium)
    assert speeds == [1.5, 1.5, 1.5, 2.0, 1.0, 2.0, 1.5]
    stats = unc.stats()
    assert stats["spreads"] == pytest.approx(SPREADS, rel=1e-12)
    assert stats["tiers"] == {"fast": 2, "medium": 4, "slow": 1} and stats["fault_count"] == 0
    assert stats["speeds"] == {"fast": 2.0, "medium": 1.5, "slow": 1.0} and stats["speed_range"] == [0.5, 2.0]
    assert policy.asked == [(1.0, 4)] * len(SPREADS)  # k = 4 samples, drawn at 1x
    unc.reset()
    assert unc.stats()["spreads"] == [] and unc.stats()["decisions"] == []  # a new episode compares afresh


def test_fixed_thresholds_and_the_reference_speed():
    unc = make_scheduler("uncertainty:k=2,low=0.15,high=0.35,fast=3,medium=2,slow=1")
    unc.bind(SampledPolicy(SPREADS, speed_range=(0.5, 4.0)))
    assert ask(unc, len(SPREADS)) == [2.0, 1.0, 2.0, 3.0, 1.0, 2.0, 1.0]  # no warm-up; 0.35 at `high` is slow
    assert unc.stats()["calibration"] == "fixed"
    # a policy trained from 1.25x: samples drawn at 1.25x, their spread read per 1x step (divided by 1.25)
    unc = make_scheduler("uncertainty:k=2,low=0.15,high=0.35")
    policy = SampledPolicy([0.25], speed_range=(1.25, 2.0))
    unc.bind(policy)
    assert ask(unc, 1) == [1.5] and policy.asked == [(1.25, 2)]  # 0.25 / 1.25 = 0.2: medium
    assert unc.stats()["spreads"] == pytest.approx([0.2]) and unc.fallback == 1.25


class PlainPolicy:
    def __call__(self, obs, instruction, speed):  # pragma: no cover - not called here
        return np.zeros((H, D))


def test_every_failure_is_the_fallback_speed_and_counted():
    unc = UncertaintyScheduler(fallback=0.75, warmup=1)
    assert ask(unc, 2) == [0.75, 0.75]  # never bound to a policy
    assert unc.stats()["faults"]["no_sampler"] == 2 and "not bound" in unc.stats()["first_fault"]
    unc.reset()
    unc.bind(PlainPolicy())  # nothing to sample: a plain callable
    assert ask(unc, 3) == [0.75] * 3
    stats = unc.stats()
    assert stats["faults"] == {"no_sampler": 3, "sample_error": 0, "bad_samples": 0} and stats["fault_count"] == 3
    assert "cannot draw extra samples from a PlainPolicy" in stats["first_fault"]
    assert stats["decisions"] == [None] * 3
    # a sampler that raises, samples that are not finite: those chunks fall back, the others decide
    unc.reset()
    policy = SampledPolicy([0.2, None, "nan", 0.1, 0.4], fail_at=(1,))
    unc.bind(policy)
    assert ask(unc, 5) == [1.5, 0.75, 0.75, 2.0, 1.0]
    stats = unc.stats()
    assert stats["faults"] == {"no_sampler": 0, "sample_error": 1, "bad_samples": 1} and stats["fault_count"] == 2
    assert stats["first_fault"] == "RuntimeError: model on fire"
    assert stats["spreads"] == pytest.approx([0.2, 0.1, 0.4])  # a failed chunk adds nothing to the calibration
    assert stats["decisions"] == [1.5, None, None, 2.0, 1.0]


def test_uncertainty_specs_and_their_errors():
    unc = make_scheduler("uncertainty:k=8,fast=2.5,medium=1.5,slow=0.75,qlow=0.3,qhigh=0.9,warmup=2,ref=1.25")
    assert (unc.k, unc.fast, unc.medium, unc.slow, unc.qlow, unc.qhigh, unc.warmup, unc.ref) == (
        8,
        2.5,
        1.5,
        0.75,
        0.3,
        0.9,
        2,
        1.25,
    )
    assert isinstance(unc.k, int) and unc.name.startswith("uncertainty:") and unc.min_speed() == 0.75
    for spec, message in [
        ("uncertainty:k=1", "integer k >= 2"),
        ("uncertainty:k=2.5", "integer k >= 2"),
        ("uncertainty:low=0.1", "both fixed thresholds low and high"),
        ("uncertainty:low=0.3,high=0.1", re.escape("0 <= low <= high, got low=0.3, high=0.1")),
        ("uncertainty:qlow=0.9,qhigh=0.5", "0 <= qlow <= qhigh <= 1"),
        ("uncertainty:fast=-2", "uncertainty scheduler fast speed"),
        ("uncertainty:samples=4", "bad uncertainty option 'samples=4'.*key one of k, fast"),
        ("uncertainity", "did you mean 'uncertainty'"),
    ]:
        with pytest.raises(ValueError, match=message):
            make_scheduler(spec)


def test_a_served_policy_is_sampled_with_seeds_of_its_own():
    from tempovla.control.policy_access import chunk_sampler, episode_seed_of

    class Client:
        def __init__(self):
            self.calls = []

        def infer(self, obs, instruction, speed, *, seed=None, num_steps=None, draw=None):
            self.calls.append((speed, seed, draw, num_steps))
            return np.full((H, D), float(len(self.calls)))

    class Served:  # what ServedChunkPolicy exposes: a client, the episode's seed and its draw counter
        def __init__(self):
            self.client, self.seed, self.draw, self.num_steps = Client(), 7, 0, 10

    policy = Served()
    sampler = chunk_sampler(policy, episode_seed_of(policy, salt=0))
    first, second = sampler({}, "x", 1.0, 3), sampler({}, "x", 1.0, 3)
    assert first.shape == (3, H, D) and list(first[:, 0, 0]) == [1.0, 2.0, 3.0] and second[0, 0, 0] == 4.0
    seeds = [c[1] for c in policy.client.calls]
    assert [c[2] for c in policy.client.calls] == [0, 1, 2, 0, 1, 2]  # draws 0..k-1 of a fresh seed per chunk
    assert len(set(seeds[:3])) == 1 and seeds[3] != seeds[0] and 7 not in seeds  # never the policy's own seed
    assert policy.draw == 0 and {c[3] for c in policy.client.calls} == {10}


# ------------------------------------------------------------------------------------------- a real (tiny) policy
@pytest.fixture(scope="module")
def tiny_policy():
    torch = pytest.importorskip("torch")
    pytest.importorskip("transformers")
    from tempovla.policy.config import ModelConfig
    from tempovla.policy.model import TempoPolicy
    from tempovla.policy.text import TextEncoder

    torch.manual_seed(0)
    cfg = ModelConfig(
        state_dim=5,
        d_model=32,
        num_heads=4,
        prefix_layers=1,
        expert_layers=1,
        mod_hidden=16,
        max_text_tokens=16,
        speed_anchors=(0.5, 1.0, 2.0),
        num_inference_steps=4,
    )
    model = TempoPolicy(cfg, TextEncoder(16))
    stats = {"state.mean": np.zeros(5), "state.std": np.ones(5), "action.mean": np.zeros(7), "action.std": np.ones(7)}
    model.normalizer.set_stats(stats)
    return model.eval()


OBS = {"state": np.array([0.1, -0.2, 0.3, 0.0, 0.5], dtype=np.float32)}


@pytest.mark.policy
def test_the_samples_of_a_trained_policy_are_its_own_chunks_under_other_noise(tiny_policy, monkeypatch):
    import torch

    from tempovla.control.policy_access import chunk_sampler
    from tempovla.policy.adapter import TorchChunkPolicy

    policy = TorchChunkPolicy(tiny_policy, num_inference_steps=4, seed=3)
    noise = torch.randn(3, H, D, generator=torch.Generator().manual_seed(11))
    real_randn = torch.randn

    def fixed_noise(*shape, generator=None, **kw):  # the policy's one draw is noise[1], the sampler's three all of it
        return noise[1:2].clone() if shape[0] == 1 else noise.clone()

    monkeypatch.setattr(torch, "randn", fixed_noise)
    sampler = chunk_sampler(policy, seed=0)
    batch = sampler(OBS, "pick up the soup", 1.0, 3)
    single = policy(OBS, "pick up the soup", 1.0)
    monkeypatch.setattr(torch, "randn", real_randn)
    assert batch.shape == (3, H, D)
    np.testing.assert_allclose(batch[1], single, atol=1e-5)  # the same input as the policy builds, the same model
    assert not np.allclose(batch[0], batch[1], atol=1e-3)  # other noise, another sample


@pytest.mark.policy
def test_sampling_never_touches_the_policys_own_noise(tiny_policy):
    from tempovla.policy.adapter import TorchChunkPolicy

    policy = TorchChunkPolicy(tiny_policy, num_inference_steps=4, seed=5)
    plain = [policy(OBS, "pick up the soup", s) for s in (1.0, 2.0, 1.0)]
    policy.reseed(5)
    unc = UncertaintyScheduler(k=4, warmup=1)
    unc.reset()
    unc.bind(policy)
    watched = []
    for i, s in enumerate((1.0, 2.0, 1.0)):
        assert unc.speed(ChunkContext(5 * i, i, OBS, "pick up the soup", ())) in (2.0, 1.5, 1.0)
        watched.append(policy(OBS, "pick up the soup", s))
    for a, b in zip(plain, watched, strict=True):
        np.testing.assert_array_equal(a, b)  # the executed chunks are the ones drawn without the scheduler
    spreads = unc.stats()["spreads"]
    assert unc.stats()["fault_count"] == 0 and len(spreads) == 3 and all(x > 0 for x in spreads)
    # the samples' noise follows the episode's seed: the same episode draws the same samples, another episode others
    again = UncertaintyScheduler(k=4, warmup=1)
    policy.reseed(5)
    again.bind(policy)
    other = UncertaintyScheduler(k=4, warmup=1)
    policy.reseed(6)
    other.bind(policy)
    for sched in (again, other):
        for i in range(3):
            sched.speed(ChunkContext(5 * i, i, OBS, "pick up the soup", ()))
    assert again.stats()["spreads"] == spreads and other.stats()["spreads"] != spreads
