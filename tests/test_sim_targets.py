"""Absolute end-effector targets from recorded demonstrations (tempovla.sim.targets): the pure rule exactly, and on a
real generated demonstration, a tracking controller that follows them along the recorded path."""

import numpy as np
import pytest

from tempovla.retime.rotations import matrix_to_quat, quat_to_matrix, rotvec_to_quat
from tempovla.sim.targets import DOWN_QUAT, absolute_actions, hemisphere


def test_the_target_of_a_step_is_the_next_pose_and_the_last_holds():
    pos = np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [0.2, 0.0, 0.9]])
    down = quat_to_matrix(DOWN_QUAT)
    turns = [quat_to_matrix(rotvec_to_quat(np.array([0.0, 0.0, a]))) @ down for a in (0.0, 0.1, 0.2)]
    out = absolute_actions(pos, np.stack(turns), np.array([-1.0, 1.0, 1.0]))
    assert out.shape == (3, 8)
    assert np.array_equal(out[:, :3], pos[[1, 2, 2]]) and np.array_equal(out[:, 7], [-1.0, 1.0, 1.0])
    for row, r in zip(out, [turns[1], turns[2], turns[2]], strict=True):
        assert np.allclose(quat_to_matrix(row[3:7]), r, atol=1e-12)
        assert row[3:7] @ DOWN_QUAT > 0  # one hemisphere, whatever sign matrix_to_quat gave
    with pytest.raises(ValueError, match="3 positions, 3 rotations, 2 commands"):
        absolute_actions(pos, np.stack(turns), np.array([1.0, 1.0]))


def test_hemisphere_flips_only_the_far_side():
    q = np.array([DOWN_QUAT, -DOWN_QUAT, matrix_to_quat(np.eye(3))])
    out = hemisphere(q)
    assert np.array_equal(out[0], DOWN_QUAT) and np.array_equal(out[1], DOWN_QUAT)
    assert out[2] @ DOWN_QUAT >= 0


@pytest.mark.sim
@pytest.mark.slow
def test_a_tracking_controller_follows_the_targets_of_a_generated_demo(tmp_path):
    import h5py

    from tempovla.cli import main
    from tempovla.data.episodes import read_episodes
    from tempovla.sim.controller import ControlledEnv
    from tempovla.sim.env import make_env

    data, out = tmp_path / "data", tmp_path / "abs"
    assert main(["generate", "--suite", "libero_object", "--tasks", "0", "--episodes-per-task", "1", "--out",
                 str(data), "--no-progress"]) == 0  # fmt: skip
    assert main(["targets", str(data), "--out", str(out), "--no-progress"]) == 0
    (src,), (ep,) = read_episodes(data), read_episodes(out)
    assert ep.attrs["layout"] == "eef_absolute_quat" and np.array_equal(ep.extras["delta_actions"], src.actions)
    assert np.array_equal(ep.attrs["init_state"], src.attrs["init_state"])  # each demo's attributes are kept
    assert np.allclose(np.linalg.norm(ep.actions[:, 3:7], axis=1), 1.0) and (ep.actions[:, 3:7] @ DOWN_QUAT > 0).all()
    with h5py.File(next(out.glob("*.hdf5"))) as f:
        assert "delta_actions" in f["data/demo_0"]
    # executed open loop by the 1x tracking controller from the demo's first state
    with make_env("libero_object", 0) as raw:
        env = ControlledEnv(raw, "track")
        env.reset(ep.states[0])
        reached = []
        for action in ep.actions:
            env.step(action)
            reached.append(env.eef_pose()[0])
    path, reached = ep.actions[:, :3], np.array(reached)
    off_path = np.linalg.norm(reached[:, None] - path[None], axis=2).min(axis=1)  # to the nearest recorded pose
    behind = np.linalg.norm(reached - path, axis=1)  # to the target of the same step
    pace = np.linalg.norm(np.diff(path, axis=0), axis=1)
    # on the path (0.3 mm median, 2.5 mm at most, measured) and about one step behind its target
    assert np.median(off_path) < 0.001 and off_path.max() < 0.005, (np.median(off_path), off_path.max())
    assert np.median(behind) < 1.25 * np.median(pace) and behind.max() < 1.5 * pace.max(), (behind, pace)
    assert main(["targets", str(data), "--out", str(data)]) == 2  # never over the source
