"""The ``tempovla stats`` command, run as a user runs it: a subprocess."""

import json
import subprocess
import sys

import pytest

SPEEDS = [0.25, 0.5, 0.75, 1.25, 1.5, 2, 3, 4]


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tempovla.cli", *args], capture_output=True, text=True, timeout=120)


def test_stats_json_on_bundled_real_teleop_exact_mode():
    proc = run("stats", "--speeds", ",".join(map(str, SPEEDS)), "--json", "--seed", "3")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["episodes"] == 7 and out["layout"] == "bimanual_eef"
    assert [row["speed"] for row in out["speeds"]] == SPEEDS
    for row in out["speeds"]:
        assert abs(row["data_ratio"] / row["speed"] - 1) < 0.01
        assert row["motion_error"] <= 1e-9
        assert 0 < row["valid_fraction"] <= 1
    assert out["tempo"]["pace_cv"]["all"]["cv_after"] < out["tempo"]["pace_cv"]["all"]["cv_before"]


def test_stats_paper_mode_falls_short_at_speed_ups():
    proc = run("stats", "--mode", "paper", "--speeds", "1.25,1.5,2", "--json", "--no-tempo")
    out = json.loads(proc.stdout)
    for row in out["speeds"]:
        assert row["data_ratio"] < row["speed"] - 0.03


def test_stats_table_output():
    proc = run("stats", "--speeds", "2")
    assert proc.returncode == 0
    assert "segments per demo" in proc.stdout and "data ratio" in proc.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["stats", "--speeds", "1,fast"], "speed 'fast' in '1,fast' is not a finite number > 0"),
        (["stats", "--speeds", "0"], "speed '0' in '0' is not a finite number > 0"),
        (["stats", "--speeds", "1,2,1.0"], "speed '1.0' in '1,2,1.0' repeats '1'"),
        (["stats", "--layout", "libro"], "did you mean 'libero'"),
        (["stats", "--layout", "libero"], "action width 14, layout 'libero' expects 7"),
        (["stats", "/no/such/file.hdf5"], "no such file or directory"),
    ],
)
def test_stats_bad_input_one_line_error(args, message):
    proc = run(*args)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_every_subcommand_has_help():
    proc = run("--help")
    assert proc.returncode == 0
    commands = [
        line.split()[0]
        for line in proc.stdout.split("COMMAND")[-1].splitlines()[1:]
        if line.startswith("    ") and not line.startswith("     ")
    ]
    assert "stats" in commands
    for cmd in commands:
        sub = run(cmd, "--help")
        assert sub.returncode == 0 and "usage:" in sub.stdout, cmd
