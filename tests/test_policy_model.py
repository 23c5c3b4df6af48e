"""The compact flow-matching VLA with the real frozen MiniLM: loss masking, sampling, conditioning hooks."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

from tempovla.policy.config import ModelConfig  # noqa: E402
from tempovla.policy.model import TempoPolicy  # noqa: E402
from tempovla.policy.text import TextEncoder  # noqa: E402

pytestmark = pytest.mark.policy

SPEEDS = (0.5, 1.0, 1.5)
STATS = {"state.mean": np.zeros(5), "state.std": np.ones(5), "action.mean": np.zeros(7), "action.std": np.ones(7)}


@pytest.fixture(scope="module")
def encoder():
    return TextEncoder(16)


def make(encoder, conditioning="text", **kw):
    torch.manual_seed(0)
    cfg = ModelConfig(
        state_dim=5,
        d_model=32,
        num_heads=4,
        prefix_layers=1,
        expert_layers=2,
        mod_hidden=16,
        max_text_tokens=16,
        conditioning=conditioning,
        speed_anchors=SPEEDS,
        **kw,
    )
    model = TempoPolicy(cfg, encoder)
    model.normalizer.set_stats(STATS)
    return model


def batch(b=4, h=10, seed=0, images=False):
    g = torch.Generator().manual_seed(seed)
    out = {
        "state": torch.randn(b, 5, generator=g),
        "actions": torch.randn(b, h, 7, generator=g),
        "action_mask": torch.ones(b, h, dtype=torch.bool),
        "speed": torch.tensor([0.5, 1.0, 1.5, 1.0][:b]),
        "instruction": ["pick up the ketchup", "pick up the soup", "pick up the ketchup", "open the drawer"][:b],
        "noise": torch.randn(b, h, 7, generator=g),
        "time": torch.rand(b, generator=g),
    }
    if images:
        out["images/agentview_rgb"] = torch.randint(0, 255, (b, 128, 128, 3), generator=g, dtype=torch.uint8)
    return out


def test_text_features_are_token_level_cached_and_see_the_speed(encoder):
    feats, mask = encoder.encode(["Perform the task at 0.5x speed. lift", "Perform the task at 1.5x speed. lift"])
    assert feats.shape == (2, 16, 384) and mask.shape == (2, 16) and mask.dtype == torch.bool
    assert torch.all(feats[~mask] == 0)
    # The pooled vectors are nearly identical; the speed's own token is not.
    pooled = (feats * mask[..., None]).sum(1) / mask.sum(1, keepdim=True)
    assert torch.nn.functional.cosine_similarity(pooled[0], pooled[1], dim=0) > 0.95
    tok = torch.nn.functional.cosine_similarity(feats[0], feats[1], dim=-1)[mask[0] & mask[1]]
    assert tok.min() < 0.8
    n = len(encoder)
    again, _ = encoder.encode(["Perform the task at 1.5x speed. lift"])
    assert len(encoder) == n and torch.equal(again[0], feats[1])  # served from the cache, bit-identical


def test_the_prompt_cache_is_bounded_least_recently_used_first_and_re_encodes_exactly():
    enc = TextEncoder(16, max_cache=2)
    first, _ = enc.encode(["lift a", "lift b"])
    enc.encode(["lift a"])  # a is now the most recently used
    enc.encode(["lift c"])  # evicts b, not a
    assert list(enc._cache) == ["lift a", "lift c"] and enc.evictions == 1
    again, _ = enc.encode(["lift b"])  # encoded again after its eviction: bit-identical (fixed-length padding)
    assert torch.equal(again[0], first[1]) and len(enc) == 2 and enc.evictions == 2
    # one call holding more distinct prompts than the bound still gets every prompt's own features
    many, _ = enc.encode(["lift a", "lift d", "lift b", "lift e"])
    assert torch.equal(many[0], first[0]) and torch.equal(many[2], first[1]) and len(enc) == 2
    enc.max_cache = 1  # lowering the bound trims at once
    assert len(enc) == 1
    with pytest.raises(ValueError, match=r"max_cache must be an integer >= 0 .* got -1"):
        TextEncoder(16, max_cache=-1)


@pytest.mark.parametrize("conditioning", ["text", "modulation", "soft_prompt"])
def test_loss_is_per_sample_and_masked(encoder, conditioning):
    model = make(encoder, conditioning)
    b = batch()
    loss = model.compute_loss(b)
    assert loss.shape == (4,) and torch.isfinite(loss).all()
    b2 = dict(b)
    b2["action_mask"] = b["action_mask"].clone()
    b2["action_mask"][0, 6:] = False
    b2["actions"] = b["actions"].clone()
    b2["actions"][0, 6:] = 1e4  # padding past the episode end: never learned
    loss2 = model.compute_loss(b2)
    assert torch.isfinite(loss2).all() and loss2[0] < 100
    assert torch.allclose(loss2[1:], loss[1:])


@pytest.mark.parametrize("conditioning", ["text", "modulation", "soft_prompt"])
def test_gradients_reach_every_module(encoder, conditioning):
    model = make(encoder, conditioning)
    opt = torch.optim.SGD(model.parameters(), lr=0.05)
    for _ in range(2):  # phi_mod's first layer is reached once its zero last layer has moved
        opt.zero_grad()
        model.compute_loss(batch()).mean().backward()
        opt.step()
    dead = [n for n, p in model.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    assert dead == []
    if conditioning == "modulation":
        assert model.speed_mod.fc2.weight.grad.abs().sum() > 0
    if conditioning == "soft_prompt":
        assert model.soft_prompt.tokens.grad.abs().sum() > 0


def test_modulation_model_ignores_the_speed_at_init(encoder):
    model = make(encoder, "modulation")
    noise = torch.randn(1, 10, 7)
    obs = {"state": np.ones(5, np.float32), "instruction": "lift"}
    slow = model.sample_actions(obs, speed=0.5, noise=noise)
    fast = model.sample_actions(obs, speed=1.5, noise=noise)
    assert torch.equal(slow, fast)  # phi_mod starts at zero: the model is unchanged by the new module


@pytest.mark.parametrize("conditioning", ["text", "soft_prompt"])
def test_the_speed_reaches_the_output_of_the_other_schemes(encoder, conditioning):
    model = make(encoder, conditioning)
    noise = torch.randn(1, 10, 7)
    obs = {"state": np.ones(5, np.float32), "instruction": "lift"}
    assert not torch.allclose(
        model.sample_actions(obs, speed=0.5, noise=noise), model.sample_actions(obs, speed=1.5, noise=noise)
    )


def test_sample_actions_shapes_determinism_and_units(encoder):
    model = make(encoder, "soft_prompt")
    model.normalizer.set_stats({**STATS, "action.mean": np.full(7, 100.0), "action.std": np.full(7, 1e-3)})
    noise = torch.randn(3, 10, 7)
    obs = {"state": np.zeros((3, 5), np.float32), "instruction": ["a", "b", "c"]}
    a1 = model.sample_actions(obs, speed=torch.tensor([0.5, 1.0, 1.5]), noise=noise, num_steps=4)
    a2 = model.sample_actions(obs, speed=torch.tensor([0.5, 1.0, 1.5]), noise=noise, num_steps=4)
    assert a1.shape == (3, 10, 7) and torch.equal(a1, a2)
    assert torch.allclose(a1.mean(), torch.tensor(100.0), atol=0.1)  # un-normalized back into data units
    with pytest.raises(ValueError, match="outside"):
        model.sample_actions(obs, speed=3.0)
    with pytest.raises(ValueError, match="speed"):
        model.sample_actions(obs, speed=float("nan"))
    with pytest.raises(ValueError, match="state has width 6, this policy was trained on width 5"):
        model.sample_actions({"state": np.zeros(6, np.float32), "instruction": "a"}, speed=1.0)


def test_image_tokens_from_the_small_cnn(encoder):
    model = make(encoder, "text", image_keys=("agentview_rgb",))
    b = batch(images=True)
    loss = model.compute_loss(b)
    loss.mean().backward()
    assert model.image_encoder.net[0].weight.grad.abs().sum() > 0
    obs = {"state": np.zeros(5, np.float32), "instruction": "x", "images/agentview_rgb": b["images/agentview_rgb"][0]}
    assert model.sample_actions(obs, speed=1.0).shape == (1, 10, 7)
    with pytest.raises(ValueError, match=r"the policy input has no 'images/agentview_rgb' \(keys: "):
        model.compute_loss({k: v for k, v in b.items() if not k.startswith("images/")})


def test_normalizer_refuses_missing_statistics(encoder):
    cfg = ModelConfig(state_dim=5, d_model=32, num_heads=4, max_text_tokens=16)
    model = TempoPolicy(cfg, encoder)
    with pytest.raises(RuntimeError, match="no statistics"):
        model.compute_loss(batch())
    with pytest.raises(ValueError, match=r"missing key 'action\.std'"):
        model.normalizer.set_stats({k: v for k, v in STATS.items() if k != "action.std"})
    with pytest.raises(ValueError, match="shape"):
        model.normalizer.set_stats({**STATS, "state.mean": np.zeros(4)})


def test_batched_modulations_match_step_by_step_sampling(encoder):
    from tempovla.policy import flow

    model = make(encoder, "modulation")
    with torch.no_grad():  # give phi_mod a non-zero output so the speed path is exercised too
        model.speed_mod.fc2.weight.normal_()
    noise = torch.randn(2, 10, 7)
    obs = {"state": np.ones((2, 5), np.float32), "instruction": ["lift", "push"]}
    speed = torch.tensor([0.5, 1.5])
    fast = model.sample_actions(obs, speed=speed, noise=noise, num_steps=5)
    with torch.no_grad():
        state = model.normalizer.state(torch.as_tensor(obs["state"]))
        prefix, mask = model.embed_prefix(state, obs["instruction"], speed)
        kv, attn = model._expert_inputs(prefix, mask)
        slow = flow.euler_integrate(lambda x, t: model.velocity(x, model.modulations(t, speed), kv, attn), noise, 5)
    assert torch.allclose(fast, model.normalizer.unaction(slow), atol=1e-5)
