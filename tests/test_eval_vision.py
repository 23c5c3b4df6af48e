"""A vision policy end to end on the real simulator: camera data generated, a policy on the two cameras and the hand's
own state trained briefly, evaluated locally and served (``tempovla serve`` on loopback, the images carried by the
client), episode by episode the same; its rows say what it read. The plumbing is tested, not skill."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("libero.libero", reason="needs the sim extra: pip install -e '.[sim]'")
pytest.importorskip("torch", reason="needs the policy extra: pip install -e '.[policy]'")

from tempovla.eval.evaluate import EvalConfig, evaluate

pytestmark = [pytest.mark.sim, pytest.mark.policy, pytest.mark.slow]

TIMING = ("wall_s", "policy_s", "scheduler_s", "run", "seen_in_training")
CAMERAS = ("agentview_rgb", "eye_in_hand_rgb")
PROPRIO = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
CONFIG = EvalConfig(
    suite="libero_object", speeds=(1.0, 1.5), episodes_per_task=2, first_episode=5, tasks=(0,), max_steps=12
)


@pytest.fixture(scope="module")
def vision_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tempovla.expert.generate import GenerateConfig, generate
    from tempovla.policy.config import ModelConfig, TrainConfig, preset
    from tempovla.policy.train import train

    root = tmp_path_factory.mktemp("vision")
    cfg = GenerateConfig("libero_object", 1, str(root / "data"), tasks=(0,), seed=3, images=True, max_attempts=3)
    generate(cfg, show_progress=False)
    model = ModelConfig(**{**preset("vision").model, "d_model": 32, "mod_hidden": 16}, image_keys=CAMERAS)
    tcfg = TrainConfig(
        data=str(root / "data"), speeds=(1.0, 1.5), steps=2, batch_size=4, warmup_steps=1, state_keys=PROPRIO
    )
    train(tcfg, model, root / "run", progress=False)
    return root / "run"


def test_a_vision_policy_reads_cameras_and_proprioception_and_serves_the_same_episodes(
    vision_run: Path, tmp_path: Path
) -> None:
    local = evaluate({"v": str(vision_run)}, CONFIG, progress=False)
    for row in local["results"]:
        assert row["inputs"] == {"cameras": list(CAMERAS), "state_keys": list(PROPRIO), "privileged": False}
        assert row["privileged"] is False
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tempovla.serve.cli",
            "--run",
            str(vision_run),
            "--port",
            "0",
            "--quiet",
            "--threads",
            "1",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        for line in proc.stdout:
            if "listening on ws://" in line:
                url = line.split("listening on ")[1].split()[0]
                break
        else:
            pytest.fail("tempovla serve did not start")
        served = evaluate({"v": url}, CONFIG, progress=False, episodes_log=tmp_path / "ep.jsonl")
    finally:
        proc.terminate()
        proc.wait(30)
    assert [r["inputs"] for r in served["results"]] == [r["inputs"] for r in local["results"]]
    strip = [[{k: v for k, v in e.items() if k not in TIMING} for e in res["per_episode"]] for res in (served, local)]
    assert strip[0] == strip[1] and len(strip[0]) == 4
