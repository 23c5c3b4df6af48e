"""``tempovla serve`` on the command line: registration, stdlib-only import, one-line errors naming the bad value."""

import argparse
import subprocess
import sys

import pytest

from tempovla.serve.cli import register, run_serve


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="tempovla")
    register(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(["serve", *argv])


def test_register_adds_serve_with_loopback_defaults():
    args = parse("--run", "RUN")
    assert args.func is run_serve
    assert (args.host, args.port, args.token_env) == ("127.0.0.1", 8765, None)


def test_module_import_is_stdlib_only():
    heavy = ("torch", "websockets", "msgpack", "numpy")
    code = f"import sys, tempovla.serve.cli; print(','.join(m for m in {heavy!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == ""


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (("--token-env", "TEMPOVLA_TEST_SURELY_UNSET"), "TEMPOVLA_TEST_SURELY_UNSET"),
        (("--max-batch", "0"), "--max-batch"),
        (("--port", "70000"), "--port"),
    ],
)
def test_bad_options_are_one_line_value_errors(argv, message, monkeypatch, tmp_path):
    monkeypatch.delenv("TEMPOVLA_TEST_SURELY_UNSET", raising=False)
    with pytest.raises(ValueError, match=message) as err:
        run_serve(parse("--run", str(tmp_path), *argv))
    assert "\n" not in str(err.value)


def test_a_missing_run_directory_is_named(tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("websockets")
    with pytest.raises(ValueError, match="nope"):
        run_serve(parse("--run", str(tmp_path / "nope"), "--port", "0"))


def test_lerobot_outside_the_plugin_environment_says_where_to_run_it(tmp_path):
    pytest.importorskip("websockets")
    if __import__("importlib").util.find_spec("lerobot_policy_tempo") is not None:
        pytest.skip("the LeRobot plugin is installed here")
    with pytest.raises(ValueError, match=r"--lerobot needs the LeRobot plugin's environment .*serve --lerobot"):
        run_serve(parse("--lerobot", str(tmp_path), "--port", "0"))


def test_run_and_lerobot_are_one_or_the_other(capsys):
    with pytest.raises(SystemExit):
        parse("--run", "RUN", "--lerobot", "CKPT")
    assert "not allowed with argument" in capsys.readouterr().err
