"""Fast checks of the generate / replay command line (no simulator needed)."""

from __future__ import annotations

import argparse

import pytest

from tempovla.eval import cli as eval_cli
from tempovla.expert import cli
from tempovla.sim.env import SUITES, cache_dir, check_suite


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tempovla")
    sub = parser.add_subparsers(dest="command", required=True)
    cli.register(sub)
    eval_cli.register(sub)
    return parser


def test_generate_arguments_parse() -> None:
    args = _parser().parse_args(
        [
            "generate",
            "--suite",
            "libero_object",
            "--episodes-per-task",
            "2",
            "--out",
            "D",
            "--tasks",
            "0,3",
            "--workers",
            "2",
            "--seed",
            "7",
            "--images",
        ]
    )
    assert args.func is cli.run_generate
    assert args.tasks == (0, 3) and args.workers == 2 and args.seed == 7 and args.images


def test_replay_arguments_parse() -> None:
    args = _parser().parse_args(["replay", "D", "--speeds", "0.75,1,1.25", "--mode", "paper", "--json"])
    assert args.func is eval_cli.run_replay
    assert args.speeds == (0.75, 1.0, 1.25) and args.mode == "paper" and args.json


def test_unknown_suite_lists_valid_names() -> None:
    with pytest.raises(ValueError) as err:
        check_suite("libero_objects")
    msg = str(err.value)
    assert "libero_objects" in msg and all(s in msg for s in SUITES) and "did you mean 'libero_object'" in msg
    assert "\n" not in msg


def test_unknown_suite_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["generate", "--suite", "nope", "--episodes-per-task", "1", "--out", "D"]) == 2
    assert "error: unknown suite 'nope'" in capsys.readouterr().err


def test_bad_mode_and_speeds_rejected(tmp_path) -> None:
    from tempovla.eval.replay import ReplayConfig

    with pytest.raises(ValueError, match="unknown mode 'fast'"):
        ReplayConfig(str(tmp_path), mode="fast")
    with pytest.raises(ValueError, match="speeds must be positive"):
        ReplayConfig(str(tmp_path), speeds=(1.0, -2.0))


def test_missing_dataset_is_a_clear_error(tmp_path) -> None:
    from tempovla.eval.replay import dataset_files

    with pytest.raises(ValueError, match="dataset not found"):
        dataset_files(tmp_path / "missing")
    with pytest.raises(ValueError, match=r"no \.hdf5 files"):
        dataset_files(tmp_path)


def test_cache_dir_follows_env(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    monkeypatch.setenv("TEMPOVLA_CACHE", str(tmp_path / "c"))
    assert cache_dir() == tmp_path / "c"
    from tempovla.sim.env import configure_libero

    assert configure_libero() == tmp_path / "c" / "libero"
    import os

    assert os.environ["LIBERO_CONFIG_PATH"] == str(tmp_path / "c" / "libero")


def test_cli_module_imports_only_stdlib() -> None:
    import subprocess
    import sys

    code = (
        "import sys, tempovla.expert.cli; "
        "print([m for m in ('libero', 'robosuite', 'mujoco', 'torch', 'h5py') if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    # numpy may come in through tempovla/__init__; the simulator and torch never do
    assert "libero" not in out and "mujoco" not in out and "torch" not in out


def test_expert_step_cap_follows_the_suite() -> None:
    """libero_10's tasks are two of the other suites' tasks in a row: its expert episodes get twice the cap."""
    from tempovla.expert.generate import EXPERT_MAX_STEPS, GenerateConfig

    caps = {s: GenerateConfig(s, 1, "D").step_cap for s in SUITES}
    assert caps == EXPERT_MAX_STEPS and caps["libero_10"] == 2 * caps["libero_goal"]
    explicit = GenerateConfig("libero_10", 1, "D", max_steps=300)
    assert explicit.step_cap == 300 and explicit.resolved()["max_steps"] == 300
    assert GenerateConfig("libero_10", 1, "D").resolved()["max_steps"] == EXPERT_MAX_STEPS["libero_10"]
    with pytest.raises(ValueError, match="max_steps must be >= 1, got 0"):
        GenerateConfig("libero_goal", 1, "D", max_steps=0)


def test_the_expert_step_cap_is_a_generate_flag(capsys: pytest.CaptureFixture[str]) -> None:
    base = ["generate", "--suite", "libero_goal", "--episodes-per-task", "1", "--out", "D"]
    assert _parser().parse_args(base).max_steps is None  # the suite's cap
    assert _parser().parse_args([*base, "--max-steps", "900"]).max_steps == 900
    assert cli.main([*base, "--max-steps", "0"]) == 2  # refused before any simulator is built
    assert "error: max_steps must be >= 1, got 0" in capsys.readouterr().err
