"""The top-level ``tempovla`` command: every stage registers or the command fails, ``--debug`` shows tracebacks,
third-party chatter is quiet unless ``--verbose`` (in the command and in the processes it starts)."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from tempovla import cli
from tempovla.quiet import QUIET_ENV, ROBOSUITE_LOGGER, silence_third_party

SRC = Path(cli.__file__).parent
COMMANDS = [
    *("stats", "export", "generate", "targets", "train", "demo"),
    *("eval", "replay", "compare", "phases", "study", "serve"),
]


def run(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "tempovla.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, **(env or {})},
    )


def _commands(parser) -> list[str]:
    sub = next(a for a in parser._actions if a.dest == "command")
    return list(sub.choices)


def test_every_stage_module_is_listed_imports_and_registers():
    on_disk = {f"tempovla.{p.parent.name}.cli" for p in SRC.glob("*/cli.py")}
    assert set(cli.STAGE_CLIS) == on_disk  # a stage with a cli.py is listed, and every listed stage exists
    assert _commands(cli.build_parser()) == COMMANDS


def test_a_missing_stage_is_an_error_not_skipped(monkeypatch):
    monkeypatch.setattr(cli, "STAGE_CLIS", (*cli.STAGE_CLIS, "tempovla.control.cli"))
    with pytest.raises(ImportError, match=r"CLI stage 'tempovla.control.cli' \(tempovla.cli.STAGE_CLIS\) does not im"):
        cli.build_parser()


def test_a_stage_whose_own_import_fails_is_an_error(monkeypatch, tmp_path):
    (tmp_path / "broken_stage_for_test.py").write_text("import tempovla_no_such_dependency\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(cli, "STAGE_CLIS", ("broken_stage_for_test",))
    with pytest.raises(ImportError, match="No module named 'tempovla_no_such_dependency'"):
        cli.build_parser()


def test_a_mistake_is_one_line_by_default():
    proc = run("stats", "--speeds", "0")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == "tempovla stats: error: speed '0' in '0' is not a finite number > 0"


@pytest.mark.parametrize(("args", "env"), [(("--debug",), {}), ((), {"TEMPOVLA_DEBUG": "1"})])
def test_debug_shows_the_traceback(args, env):
    proc = run(*args, "stats", "--speeds", "0", env=env)
    assert proc.returncode == 1
    assert proc.stderr.startswith("Traceback (most recent call last):")
    assert 'cli.py", line' in proc.stderr and "in parse_speeds" in proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == "ValueError: speed '0' in '0' is not a finite number > 0"


def test_debug_in_process_reraises_and_is_passed_on_to_child_processes(monkeypatch):
    monkeypatch.delenv("TEMPOVLA_DEBUG", raising=False)
    with pytest.raises(ValueError, match="speed '0' in '0'"):
        cli.main(["--debug", "stats", "--speeds", "0"])
    assert "TEMPOVLA_DEBUG" not in os.environ  # set for the command only
    assert cli.main(["stats", "--speeds", "0"]) == 2


# ---------------------------------------------------------------------------------------------------- third parties
def test_silence_third_party_quiets_only_the_noisy_packages():
    logger = logging.getLogger(ROBOSUITE_LOGGER)
    level = logger.level
    try:
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            silence_third_party()
            for module in (
                "robosuite.utils.log_utils",
                "libero",
                "libero.libero.envs",
                "tempovla.sim.env",
                "robosuitex",
            ):
                warnings.warn_explicit(module, UserWarning, "x.py", 1, module=module)
        assert [str(w.message) for w in seen] == ["tempovla.sim.env", "robosuitex"]
        assert logger.level == logging.ERROR
    finally:
        logger.setLevel(level)


GENERATE_BAD_TASK = ["generate", "--suite", "libero_object", "--episodes-per-task", "1", "--tasks", "99"]


@pytest.fixture
def libero():
    pytest.importorskip("libero.libero", reason="needs the sim extra: pip install -e '.[sim]'")


def test_liberos_info_lines_are_quiet_in_the_command_unless_verbose(libero, capsys, monkeypatch, tmp_path):
    monkeypatch.delenv(QUIET_ENV, raising=False)
    out = str(tmp_path / "d")
    assert cli.main([*GENERATE_BAD_TASK, "--out", out]) == 2  # builds the suite, then refuses the task
    quiet = capsys.readouterr()
    assert quiet.out == "" and "task index 99 out of range" in quiet.err
    assert QUIET_ENV not in os.environ  # restored after the command
    assert cli.main(["--verbose", *GENERATE_BAD_TASK, "--out", out]) == 2
    assert "[info] Applying task order" in capsys.readouterr().out


@pytest.mark.parametrize("quiet", ["1", "0"])
def test_the_demos_child_processes_inherit_quiet(libero, monkeypatch, tmp_path, quiet):
    from tempovla.eval.demo import run_cli

    monkeypatch.setenv(QUIET_ENV, quiet)  # what `tempovla demo` (quiet) or `tempovla --verbose demo` sets
    log = tmp_path / "generate.log"
    assert run_cli([*GENERATE_BAD_TASK, "--out", str(tmp_path / "d")], log).wait() == 2
    text = log.read_text()
    assert "task index 99 out of range" in text
    assert ("[info]" in text) == (quiet == "0")


@pytest.mark.parametrize("quiet", [None, "1"])
def test_robosuite_macro_warnings_are_quiet_only_on_request(libero, quiet):
    # a library user keeps Python's default behaviour; TEMPOVLA_QUIET=1 (the CLI's default) opts in
    code = "from tempovla.sim.env import configure_libero; configure_libero(); import robosuite"
    env = {k: v for k, v in os.environ.items() if k != QUIET_ENV}
    if quiet:
        env[QUIET_ENV] = quiet
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
    assert ("No private macro file found" in proc.stderr) == (quiet is None)


def test_every_long_running_command_takes_no_progress():
    from tempovla.cli import build_parser

    parser = build_parser()
    for argv in (
        ["eval", "--run", "a=runs/a", "--suite", "libero_object", "--json", "o.json"],
        ["generate", "--suite", "libero_object", "--episodes-per-task", "1", "--out", "d"],
        ["replay", "d"],
    ):
        assert parser.parse_args(argv).no_progress is False
        assert parser.parse_args([*argv, "--no-progress"]).no_progress is True
