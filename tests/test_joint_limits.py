"""tools/joint_limits.py, run as a user would on the real simulator: joints near their limits, and the re-timed
replays of the demos that reach them."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("libero.libero", reason="needs the sim extra: pip install -e '.[sim]'")
h5py = pytest.importorskip("h5py")

pytestmark = pytest.mark.sim
ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "tools" / "joint_limits.py"
STEPS = 4


def write_demo(path: Path) -> None:
    """One still demo of libero_object task 0 from its first fixed initial state: ``STEPS`` zero-motion actions."""
    from tempovla.sim.env import init_states

    state = init_states("libero_object", 0)[0]
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["suite"], data.attrs["task_index"] = "libero_object", 0
        actions = np.zeros((STEPS, 7))
        actions[:, 6] = -1.0  # the gripper held open
        data.create_dataset("demo_0/actions", data=actions)
        data.create_dataset("demo_0/states", data=np.repeat(state[None], STEPS, axis=0))


def run_tool(tmp_path: Path, margin: str) -> tuple[dict, str]:
    """The tool's ``--json`` over the demo, with a replay result in which the demo fails at 0.5x, succeeds at 2x."""
    write_demo(tmp_path / "libero_object_task0_demo.hdf5")
    replay = {
        "per_episode": [
            {"file": "libero_object_task0_demo.hdf5", "episode": "demo_0", "speed": s, "success": ok}
            for s, ok in ((0.5, False), (1.0, True), (2.0, True))
        ]
    }
    (tmp_path / "replay.json").write_text(json.dumps(replay))
    out = tmp_path / "limits.json"
    cmd = [sys.executable, str(SCRIPT), str(tmp_path), "--replay", str(tmp_path / "replay.json"), "--margin", margin]
    done = subprocess.run([*cmd, "--json", str(out)], capture_output=True, text=True, check=True)
    return json.loads(out.read_text()), done.stdout


def test_every_joint_counts_near_a_limit_under_a_margin_wider_than_its_range(tmp_path: Path) -> None:
    # 10 rad from either end: every arm joint of the Panda is "near" at every step; the re-timed replays (not 1x)
    # of the demo count under each joint, none under "clear"
    result, printed = run_tool(tmp_path, "10")
    assert "1 of 1 demos come within 10.0 rad of a joint limit" in printed
    (demo,) = result["demos"]
    assert demo["steps"] == [STEPS] * 7
    assert result["retimed"]["clear"] == {"demos": 0, "retimed": 0, "successes": 0}
    assert result["retimed"]["joint1"] == result["retimed"]["joint7"] == {"demos": 1, "retimed": 2, "successes": 1}


@pytest.mark.slow
def test_a_still_arm_from_its_initial_state_is_clear_of_every_limit(tmp_path: Path) -> None:
    result, printed = run_tool(tmp_path, "0.001")
    assert "0 of 1 demos come within 0.001 rad of a joint limit" in printed
    assert result["demos"][0]["steps"] == [0] * 7
    assert result["retimed"] == {"clear": {"demos": 1, "retimed": 2, "successes": 1}}
