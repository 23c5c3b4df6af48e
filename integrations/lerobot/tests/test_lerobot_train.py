"""``lerobot-train --policy.type=smolvla_tempo`` (the console script) and ``pi05_tempo`` (lerobot-train's main() with
the tiny patches) train on a tempovla export for two steps with online VSTA, and their checkpoints reload."""

import pytest
from lerobot_policy_tempo.train_check import run


@pytest.mark.parametrize("policy", ["smolvla_tempo", "pi05_tempo"])
def test_lerobot_train_runs_a_tempo_policy_on_an_export(exported, tmp_path, policy):
    root, _ = exported
    summary = run(policy, root, "tempovla/libero_like", tmp_path, steps=2, batch=4, timeout=600)
    assert len(summary["losses"]) == 2 and all(0 < loss < 100 for loss in summary["losses"])
    assert summary["conditioning"] == "text" and summary["chunk_shape"] == [1, 10, 7]
    assert "Perform the task at 1.5x speed. pick up the milk" in summary["prompt"]  # pi0.5 wraps it in Task: ...
    assert summary["speed_changes_chunk"]
