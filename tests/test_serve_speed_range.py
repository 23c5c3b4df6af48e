"""One speed-range rule for every conditioning scheme, locally and served: refused (default) or clamped and reported.

Issue 14: a text-prefix run trained on 0.5-1.5 answered a request at speed 9 with a chunk and no word of warning.
"""

from __future__ import annotations

import numpy as np
import pytest

from tempovla.policy.config import ModelConfig, TrainConfig, resolve_speed

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")
pytest.importorskip("websockets")

from tempovla.policy.model import TempoPolicy  # noqa: E402
from tempovla.policy.text import TextEncoder  # noqa: E402
from tempovla.serve.client import PolicyClient  # noqa: E402
from tempovla.serve.protocol import RemoteError  # noqa: E402
from tempovla.serve.server import PolicyServer, model_metadata  # noqa: E402

pytestmark = pytest.mark.policy
SPEEDS = (0.5, 1.0, 1.5)
SCHEMES = ("text", "modulation", "soft_prompt")
STATS = {"state.mean": np.zeros(5), "state.std": np.ones(5), "action.mean": np.zeros(7), "action.std": np.ones(7)}
OBS = {"state": np.linspace(-1, 1, 5).astype(np.float32), "instruction": "lift the block"}


def test_resolve_speed_keeps_inside_refuses_or_clamps_outside():
    assert resolve_speed(0.75, (0.5, 1.5)) == 0.75
    assert resolve_speed(1.5 * (1 + 1e-7), (0.5, 1.5)) == 1.5 * (1 + 1e-7)  # round-off of an end is not outside
    with pytest.raises(ValueError, match=r"speed 9 is outside the policy's training range \[0.5, 1.5\]"):
        resolve_speed(9, (0.5, 1.5))
    assert resolve_speed(9, (0.5, 1.5), "clamp") == 1.5
    assert resolve_speed(0.1, (0.5, 1.5), "clamp") == 0.5
    with pytest.raises(ValueError, match="did you mean 'clamp'"):
        resolve_speed(1.0, (0.5, 1.5), "clmap")
    with pytest.raises(ValueError, match="speed"):
        resolve_speed(-1.0, (0.5, 1.5), "clamp")


@pytest.fixture(scope="module")
def encoder():
    return TextEncoder(16)


def make(encoder, conditioning, out_of_range="error"):
    torch.manual_seed(0)
    cfg = ModelConfig(
        state_dim=5,
        d_model=32,
        num_heads=4,
        prefix_layers=1,
        expert_layers=1,
        mod_hidden=16,
        max_text_tokens=16,
        conditioning=conditioning,
        speed_anchors=SPEEDS,
        out_of_range=out_of_range,
    )
    model = TempoPolicy(cfg, encoder).eval()
    model.normalizer.set_stats(STATS)
    if model.speed_mod is not None:  # phi_mod starts at zero: make the speed matter, so a clamp is visible
        torch.nn.init.normal_(model.speed_mod.fc2.weight, std=0.5)
    return model


@pytest.mark.parametrize("conditioning", SCHEMES)
def test_sample_actions_applies_the_same_rule_under_every_scheme(encoder, conditioning, caplog):
    strict, lenient = make(encoder, conditioning), make(encoder, conditioning, "clamp")
    noise = torch.randn(1, 10, 7, generator=torch.Generator().manual_seed(1))
    with pytest.raises(ValueError, match=r"speed 9 is outside the policy's training range \[0.5, 1.5\]"):
        strict.sample_actions(OBS, speed=9.0, noise=noise)
    with pytest.raises(ValueError, match=r"speed 0.25 is outside"):
        strict.sample_actions({**OBS, "state": np.stack([OBS["state"]] * 2)}, speed=[1.0, 0.25])
    at = {s: lenient.sample_actions(OBS, speed=s, noise=noise) for s in (0.1, 0.5, 1.5, 9.0)}
    assert torch.equal(at[9.0], at[1.5]) and torch.equal(at[0.1], at[0.5])  # exactly the end's chunk
    assert not torch.equal(at[0.5], at[1.5])  # the speed reaches the output, so the equalities above say something
    assert "speed 9 is outside the training range; clamped to 1.5" in caplog.text
    # the evaluator's override for a baseline it is told to run elsewhere
    assert torch.equal(strict.sample_actions(OBS, speed=9.0, noise=noise, out_of_range="clamp"), at[1.5])


@pytest.fixture(scope="module", params=["error", "clamp"])
def served(request, encoder):
    """A text-prefix policy (the issue's case) served on loopback under each rule."""
    model = make(encoder, "text", request.param)
    meta = model_metadata(model.config, TrainConfig(speeds=SPEEDS, layout="libero"), "text_run")
    srv = PolicyServer(model, meta, port=0).start()
    with PolicyClient(srv.url, timeout=20, retry_for=5) as client:
        yield request.param, model, srv, client
    srv.stop()


def test_the_server_refuses_or_clamps_by_the_policy_rule_and_reports_it(served):
    rule, model, _srv, client = served
    health = client.health()
    assert health["model"]["speed_range"] == [0.5, 1.5] and health["model"]["out_of_range"] == rule
    inside = client.infer_full(OBS, OBS["instruction"], 0.75, seed=3)
    assert inside["speed"] == inside["requested_speed"] == 0.75 and inside["clamped"] is False
    if rule == "error":
        with pytest.raises(RemoteError) as err:
            client.infer(OBS, OBS["instruction"], 9.0, seed=3)
        assert err.value.code == "bad_request"
        assert "speed 9 is outside the policy's training range [0.5, 1.5]" in err.value.remote_message
        assert client.infer(OBS, OBS["instruction"], 1.5, seed=3).shape == (10, 7)  # the connection stays usable
        return
    out = client.infer_full(OBS, OBS["instruction"], 9.0, seed=3)
    assert out["clamped"] is True and out["speed"] == 1.5 and out["requested_speed"] == 9.0
    end = client.infer_full(OBS, OBS["instruction"], 1.5, seed=3)
    np.testing.assert_array_equal(out["actions"], end["actions"])
    # and the local model under the same rule gives the same chunk for the same noise
    noise = torch.randn(1, 10, 7, generator=torch.Generator().manual_seed(3))
    local = model.sample_actions(OBS, speed=9.0, noise=noise)[0].numpy()
    np.testing.assert_allclose(out["actions"], local, rtol=0, atol=1e-5)


def test_draw_picks_the_seed_generators_chunk_as_a_local_episode_draws_them(served):
    """``draw`` k with ``seed`` is the (k+1)-th (1, H, D) noise draw of a generator seeded once: what the evaluator's
    local policy draws for chunk k of an episode, so a served episode reproduces a local one."""
    _rule, model, _srv, client = served
    gen = torch.Generator().manual_seed(21)
    for k in range(3):
        noise = torch.randn(1, 10, 7, generator=gen)
        want = model.sample_actions(OBS, speed=1.0, noise=noise)[0].numpy()
        got = client.infer(OBS, OBS["instruction"], 1.0, seed=21, draw=k)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    for bad, field in (({"draw": 2}, "needs a 'seed'"), ({"seed": 1, "draw": -1}, "'draw' must be an integer")):
        with pytest.raises(RemoteError, match=field):
            client.infer(OBS, OBS["instruction"], 1.0, **bad)
