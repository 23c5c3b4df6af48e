"""Absolute targets relative to the hand's position at a chunk's start (``ModelConfig.action_origin``): the training
targets, their statistics and the run-time conversion back to the world frame, exactly."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from tempovla.data.episodes import Episode  # noqa: E402
from tempovla.policy.dataset import VSTADataset, compute_stats, origin_offsets, prepare_demos  # noqa: E402
from tempovla.policy.transforms import add_action_origin  # noqa: E402
from tempovla.retime import ActionLayout  # noqa: E402
from tempovla.sim.targets import DOWN_QUAT  # noqa: E402

pytestmark = pytest.mark.policy
ABSOLUTE = ActionLayout.preset("eef_absolute_quat")
STEP = np.array([0.004, -0.002, 0.001])  # metres per frame: a straight reach


def reach(name: str, start: np.ndarray, frames: int = 40) -> Episode:
    """A hand moving by STEP each frame; the target of frame t is the position at t + 1 (tempovla targets' rule)."""
    hand = start + STEP * np.arange(frames + 1)[:, None]
    actions = np.concatenate([hand[1:], np.tile(DOWN_QUAT, (frames, 1)), -np.ones((frames, 1))], axis=1)
    obs = {"robot0_eef_pos": hand[:-1].astype(np.float32), "state": np.zeros((frames, 2), np.float32)}
    return Episode(name, actions, obs=obs)


@pytest.fixture(scope="module")
def demos():
    eps = [reach("demo_0", np.array([0.1, 0.0, 1.0])), reach("demo_1", np.array([-0.2, 0.3, 0.9]))]
    return prepare_demos(eps, ABSOLUTE, action_origin="robot0_eef_pos")


def test_targets_are_offsets_from_the_chunk_start(demos):
    ds = VSTADataset(demos, (1.0,), ABSOLUTE, 5, seed=0)
    for i in range(20):
        item = ds[i]
        demo, src = demos[int(item["demo"])], int(item["source"])
        n = int(item["action_mask"].sum())
        # at 1x the chunk is the source's own next targets: k + 1 steps of STEP from the hand at the chunk's start
        want = STEP * np.arange(1, n + 1)[:, None] + (demo.actions[src, :3] - STEP - demo.origins[src])
        np.testing.assert_allclose(item["actions"][:n, :3], want, atol=1e-6)
        np.testing.assert_allclose(item["actions"][:n, 3:7], np.tile(DOWN_QUAT, (n, 1)), atol=1e-6)


def test_a_faster_chunk_reaches_further_from_the_same_origin(demos):
    far = [float(np.abs(VSTADataset(demos, (s,), ABSOLUTE, 5, seed=0)[3]["actions"][4, 0])) for s in (1.0, 2.0)]
    assert far[1] > 1.5 * far[0]


def test_statistics_are_those_of_the_offsets(demos):
    stats = compute_stats(demos, origin_span=3)
    # offsets k = 0, 1, 2 frames ahead are STEP * (k + 1), from 40, 39 and 38 frames (up to float32 hand rounding)
    multiples = np.repeat([1.0, 2.0, 3.0], [40, 39, 38])
    np.testing.assert_allclose(stats["action.mean"][:3], STEP * multiples.mean(), atol=1e-6)
    np.testing.assert_allclose(stats["action.std"][:3], np.abs(STEP) * multiples.std(), atol=1e-6)
    assert origin_offsets(demos[0], 3).shape == (40 + 39 + 38, 3)
    world = compute_stats(prepare_demos([reach("demo_0", np.array([0.1, 0.0, 1.0]))], ABSOLUTE))
    assert world["action.mean"][0] > 0.1  # without an origin, the world positions


def test_the_run_time_conversion_inverts_the_training_targets(demos):
    demo, src = demos[0], 7
    offsets = demo.actions[src : src + 5].copy()
    offsets[:, :3] -= demo.origins[src]
    back = add_action_origin(offsets.astype(np.float32), {"robot0_eef_pos": demo.origins[src]}, "robot0_eef_pos")
    np.testing.assert_allclose(back, demo.actions[src : src + 5], atol=1e-6)
    assert add_action_origin(offsets, {}, "") is offsets


def test_bad_input_is_named():
    ep = reach("demo_0", np.zeros(3))
    with pytest.raises(ValueError, match="columns 0-2"):
        prepare_demos(
            [Episode("d", np.zeros((10, 7)), obs={"robot0_eef_pos": np.zeros((10, 3))})],
            ActionLayout.preset("libero"),
            action_origin="robot0_eef_pos",
        )
    with pytest.raises(ValueError, match="no obs/hand_pos"):
        prepare_demos([ep], ABSOLUTE, action_origin="hand_pos")
    short = Episode("demo_s", ep.actions, obs={**ep.obs, "robot0_eef_pos": ep.obs["robot0_eef_pos"][:-1]})
    with pytest.raises(ValueError, match=r"has shape \(39, 3\), expected \(40, 3\)"):
        prepare_demos([short], ABSOLUTE, action_origin="robot0_eef_pos")
    with pytest.raises(ValueError, match="lacks"):
        add_action_origin(np.zeros((5, 8)), {"state": np.zeros(2)}, "robot0_eef_pos")
    with pytest.raises(ValueError, match="3-vector"):
        add_action_origin(np.zeros((5, 8)), {"robot0_eef_pos": np.zeros(4)}, "robot0_eef_pos")


def test_a_served_policy_of_offsets_gives_the_local_world_targets():
    from tempovla.policy.adapter import ServedChunkPolicy, TorchChunkPolicy
    from tempovla.policy.config import ModelConfig, TrainConfig
    from tempovla.policy.model import TempoPolicy
    from tempovla.policy.text import TextEncoder
    from tempovla.serve.server import PolicyServer, model_metadata

    torch.manual_seed(0)
    cfg = ModelConfig(
        state_dim=2, action_dim=8, horizon=5, d_model=32, num_heads=4, prefix_layers=1, expert_layers=1,
        max_text_tokens=16, speed_anchors=(1.0, 2.0), action_origin="robot0_eef_pos",
    )  # fmt: skip
    model = TempoPolicy(cfg, TextEncoder(16)).eval()
    model.normalizer.set_stats(
        {"state.mean": np.zeros(2), "state.std": np.ones(2), "action.mean": np.zeros(8), "action.std": np.ones(8)}
    )
    obs = {"state": np.array([0.1, -0.2], np.float32), "robot0_eef_pos": np.array([0.5, -0.1, 1.2], np.float32)}
    local = TorchChunkPolicy(model, seed=3)
    meta = model_metadata(cfg, TrainConfig(speeds=(1.0, 2.0), layout="eef_absolute_quat"), "origin_run")
    assert meta["action_origin"] == "robot0_eef_pos"
    srv = PolicyServer(model, meta, port=0).start()
    try:
        served = ServedChunkPolicy(srv.url, seed=3)
        try:
            want = local(obs, "pick up the box", 2.0)
            got = served(obs, "pick up the box", 2.0)
        finally:
            served.close()
    finally:
        srv.stop()
    np.testing.assert_allclose(got, want, atol=1e-5)
    # the world targets are the model's offsets plus the hand: moving the hand moves every target with it
    moved = TorchChunkPolicy(model, seed=3)(
        {**obs, "robot0_eef_pos": obs["robot0_eef_pos"] + 1}, "pick up the box", 2.0
    )
    np.testing.assert_allclose(moved[:, :3] - want[:, :3], 1.0, atol=1e-5)
    np.testing.assert_allclose(moved[:, 3:], want[:, 3:], atol=1e-6)
