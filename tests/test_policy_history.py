"""Observation history: the past state a re-timed sample carries, the one a running policy is shown, and the places
that cannot carry it saying so."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("safetensors")
pytest.importorskip("transformers")

from tempovla.data.episodes import Episode, write_episodes  # noqa: E402
from tempovla.policy.adapter import TorchChunkPolicy  # noqa: E402
from tempovla.policy.config import ModelConfig, TrainConfig  # noqa: E402
from tempovla.policy.dataset import VSTADataset, past_frame, prepare_demos  # noqa: E402
from tempovla.policy.synthetic import reach_episodes  # noqa: E402
from tempovla.policy.train import load_policy, train  # noqa: E402
from tempovla.retime import ActionLayout, retime  # noqa: E402

pytestmark = pytest.mark.policy
LAYOUT = ActionLayout.preset("libero")
MODEL = dict(d_model=32, num_heads=4, prefix_layers=1, expert_layers=1, mod_hidden=16, max_text_tokens=16)


def steady_episode(length: int = 80) -> Episode:
    """One motion segment (a constant reach along x, the gripper open): re-timing spaces its steps evenly, and the
    state is the frame's own index, so a sample's state says which frame it is."""
    actions = np.tile([0.4, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0], (length, 1))
    states = np.repeat(np.arange(length, dtype=np.float32)[:, None], 2, axis=1)
    return Episode("steady", actions, obs={"state": states}, attrs={"language_instruction": "reach"})


@pytest.mark.parametrize("speed", [0.5, 1.0, 1.5, 2.0])
def test_the_past_frame_lies_lag_times_the_speed_source_frames_back(speed):
    r = retime(steady_episode().actions, speed, LAYOUT, rng=np.random.default_rng(0))
    for j in np.flatnonzero(r.valid):
        src = int(r.source[j])
        if j >= 4:  # past the first step (its length is the random chunk-start offset), each covers `speed` frames
            assert past_frame(r.time, int(j), 3, 80) == int(np.floor(src - 3 * speed + 1e-9))
        assert past_frame(r.time, int(j), 0, 80) == src  # no lag: the frame itself
    assert past_frame(r.time, 0, 5, 80) == 0  # before the first step: the episode's first frame


def test_a_sample_with_history_carries_its_frame_and_the_one_lag_steps_back():
    demos = prepare_demos([steady_episode()], LAYOUT)
    speeds = (0.5, 1.0, 1.5, 2.0)
    plain = VSTADataset(demos, speeds, LAYOUT, 10, seed=1)
    ds = VSTADataset(demos, speeds, LAYOUT, 10, seed=1, history_lag=4)
    checked = 0
    for i in range(200):
        item = ds[i]
        src, s = int(item["source"]), float(item["speed"])
        assert item["state"].shape == (4,) and plain[i]["state"].shape == (2,)
        np.testing.assert_array_equal(item["state"][:2], [src, src])  # the current state comes first
        np.testing.assert_array_equal(item["actions"], plain[i]["actions"])  # the rest of the sample is unchanged
        if src >= 4 * s + 2:  # far enough in that the lag stays inside the segment's evenly spaced steps
            assert item["state"][2] == np.floor(src - 4 * s + 1e-9)
            checked += 1
        assert item["state"][2] <= src
    assert checked > 100


@pytest.fixture(scope="module")
def history_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("history")
    write_episodes(root / "reach.hdf5", reach_episodes(4, seed=2), compression=None)
    train_cfg = TrainConfig(data=str(root / "reach.hdf5"), speeds=(0.5, 1.0, 1.5), steps=2, batch_size=8, seed=5)
    train(train_cfg, ModelConfig(history_lag=2, **MODEL), root / "run")
    return root / "run"


def test_a_history_policy_normalizes_both_states_alike_and_names_the_width_it_wants(history_run):
    model = load_policy(history_run)
    assert model.config.history_lag == 2 and model.config.state_dim == 10 and model.config.state_input_dim == 20
    mean, std = model.normalizer.state_mean, model.normalizer.state_std
    assert mean.shape == (20,) and torch.equal(mean[:10], mean[10:]) and torch.equal(std[:10], std[10:])
    with pytest.raises(ValueError, match=r"width 10, this policy was trained on width 20 \(10 now and 10 from 2 steps"):
        model.sample_actions({"state": np.zeros(10), "instruction": "lift the red block"}, speed=1.0)


def test_the_chunk_policy_adds_the_state_of_lag_steps_ago_and_forgets_it_at_reset(history_run):
    policy = TorchChunkPolicy(load_policy(history_run))
    obs = [{"state": np.full(10, float(t), np.float32)} for t in range(5)]
    with pytest.raises(ValueError, match="observe"):
        policy(obs[0], "lift the red block", 1.0)  # never shown an observation: no history to give
    policy.reset()
    policy.observe(obs[0])
    assert policy.history[0][0] == 0  # the first state stands in while there are fewer than the lag
    for o in obs[1:4]:
        policy.observe(o)
    assert [h[0] for h in policy.history] == [1, 2, 3]  # after states 0..3: the one 2 steps before 3 comes first
    chunk = policy(obs[3], "lift the red block", 1.0)
    assert chunk.shape == (10, 7) and np.isfinite(chunk).all()
    policy.reset()
    assert len(policy.history) == 0


def test_the_lag_must_not_be_negative():
    with pytest.raises(ValueError, match="history_lag must be >= 0, got -1"):
        ModelConfig(history_lag=-1)


def test_serving_a_history_policy_is_refused_up_front(history_run):
    from tempovla.serve.server import load_server

    with pytest.raises(ValueError, match=r"sees the state of 2 steps ago \(history_lag\)"):
        load_server(history_run)


def test_the_speed_probe_gives_a_history_policy_the_past_state_of_each_speed(history_run):
    from tempovla.policy.speed_probe import speed_magnitudes

    held = prepare_demos(reach_episodes(2, seed=9), LAYOUT)
    out = speed_magnitudes(load_policy(history_run), held, (0.5, 1.5), LAYOUT, num_obs=16, batch=8)
    assert [row["speed"] for row in out["per_speed"]] == [0.5, 1.0, 1.5]
    assert all(np.isfinite(row["magnitude"]) and row["magnitude"] > 0 for row in out["per_speed"])
