"""The helpers written once (``tempovla.common``): speeds, "did you mean", atomic writes."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tempovla.common import (
    atomic_path,
    check_at_least,
    check_speed,
    did_you_mean,
    format_speed,
    parse_speeds,
    unknown_choice,
    write_bytes_atomic,
    write_json_atomic,
    write_text_atomic,
)

# ------------------------------------------------------------------------------------------------------------ speeds


def test_parse_speeds_keeps_the_given_order_and_accepts_sequences():
    assert parse_speeds("1.5,0.5, 1 ,0.75") == (1.5, 0.5, 1.0, 0.75)
    assert parse_speeds("0.5,1,") == (0.5, 1.0)  # an empty entry (a trailing comma) is skipped
    assert parse_speeds([2, "0.5", np.float64(1.25)]) == (2.0, 0.5, 1.25)
    assert all(type(s) is float for s in parse_speeds([np.float32(0.5), 1]))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("1,fast", "speed 'fast' in '1,fast' is not a finite number > 0"),
        ("0,1", "speed '0' in '0,1' is not a finite number > 0"),
        ("-0.5", "speed '-0.5' in '-0.5' is not a finite number > 0"),
        ("1,nan", "speed 'nan' in '1,nan' is not a finite number > 0"),
        ("inf", "speed 'inf' in 'inf' is not a finite number > 0"),
        ("0.5,1,1.0", "speed '1.0' in '0.5,1,1.0' repeats '1'; give each speed once"),
        ("2,2", "speed '2' in '2,2' repeats '2'; give each speed once"),
        (",", "no speeds given in ','"),
        ("", "no speeds given in ''"),
        ((1.0, 0.0), "speed 0.0 in (1.0, 0.0) is not a finite number > 0"),
        ((1.0, 1), "speed 1 in (1.0, 1) repeats 1.0; give each speed once"),
    ],
)
def test_parse_speeds_names_the_bad_value(text, message):
    with pytest.raises(ValueError) as err:
        parse_speeds(text)
    assert str(err.value) == message


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (0, "fixed speed must be a positive finite number, got 0"),
        (-1.0, "fixed speed must be a positive finite number, got -1.0"),
        (float("nan"), "fixed speed must be a positive finite number, got nan"),
        ("x", "fixed speed must be a number, got 'x'"),
        (None, "fixed speed must be a number, got None"),
    ],
)
def test_check_speed_names_what_and_the_value(value, message):
    with pytest.raises(ValueError) as err:
        check_speed(value, "fixed speed")
    assert str(err.value) == message


def test_check_speed_returns_a_float():
    assert check_speed("1.25") == 1.25 and type(check_speed(np.int64(2))) is float


def _prefix_rule_of_today(s: float) -> str:
    # the text-prefix spelling that trained policies have seen (policy/conditioning.py before the helper existed)
    return f"{round(s, 4):.4f}".rstrip("0").rstrip(".")


@pytest.mark.parametrize(
    ("speed", "text"),
    [
        (0.5, "0.5"),
        (0.75, "0.75"),
        (1, "1"),
        (1.0, "1"),
        (1.25, "1.25"),
        (1.5, "1.5"),
        (2.0, "2"),
        (10.0, "10"),
        (100.0, "100"),
        (0.7500000001, "0.75"),
        (1 / 3, "0.3333"),
        (1.33336, "1.3334"),
        (0.0001, "0.0001"),
        (np.float32(0.75), "0.75"),
        ("1.50", "1.5"),
    ],
)
def test_format_speed_spells_as_the_text_prefix(speed, text):
    assert format_speed(speed) == text


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, "fast"])
def test_format_speed_refuses_what_is_not_a_speed(bad):
    with pytest.raises(ValueError, match=r"^speed must be a (positive finite )?number, got"):
        format_speed(bad)


def test_format_speed_is_the_prefix_rule_on_many_speeds_and_round_trips():
    rng = np.random.default_rng(0)
    speeds = np.concatenate([rng.uniform(0.05, 4.0, 2000), np.round(rng.uniform(0.1, 3.0, 2000), 2), [1e-3, 7.0]])
    for s in speeds:
        text = format_speed(s)
        assert text == _prefix_rule_of_today(float(s))
        assert format_speed(float(text)) == text  # a spelling read back spells itself
        assert math.isclose(float(text), s, rel_tol=0, abs_tol=5e-5 + 1e-12)


def test_text_prefix_and_format_speed_are_one_spelling():
    pytest.importorskip("torch")
    from tempovla.policy.conditioning import TextPrefix

    assert TextPrefix()("pick up the soup", 0.75) == "Perform the task at 0.75x speed. pick up the soup"
    assert TextPrefix()("go", 1.0) == "Perform the task at 1x speed. go"


# ------------------------------------------------------------------------------------------------------------- names


def test_did_you_mean_is_the_closest_name_or_nothing():
    assert did_you_mean("libro", ("libero", "bimanual_eef", "joint_velocity")) == " (did you mean 'libero'?)"
    assert did_you_mean("stif", {"default": 1, "stiff": 2}) == " (did you mean 'stiff'?)"  # a dict's keys
    assert did_you_mean("zzzz", ("libero", "bimanual_eef")) == ""


def test_unknown_choice_is_one_line_naming_the_value_hint_and_choices():
    err = unknown_choice("txt", ("text", "modulation", "soft_prompt"), "conditioning")
    assert isinstance(err, ValueError)
    assert (
        str(err) == "unknown conditioning 'txt' (did you mean 'text'?); expected one of text, modulation, soft_prompt"
    )
    assert str(unknown_choice("q", ["a", "b"], "mode")) == "unknown mode 'q'; expected one of a, b"


# ------------------------------------------------------------------------------------------------------ atomic files


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_write_json_atomic_writes_numpy_and_paths_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "sub" / "out.json"  # the folder is created
    obj = {"b": np.float64(0.5), "a": np.arange(3), "p": Path("/x/y"), "n": np.int64(2), "ok": np.bool_(True)}
    assert write_json_atomic(path, obj, sort_keys=True) == path
    assert (
        path.read_text()
        == json.dumps({"a": [0, 1, 2], "b": 0.5, "n": 2, "ok": True, "p": "/x/y"}, indent=1, sort_keys=True) + "\n"
    )
    assert _leftovers(path.parent) == []
    write_json_atomic(path, [1], indent=2)
    assert path.read_text() == "[\n  1\n]\n"


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "out.json"
    write_json_atomic(path, {"v": 1})
    with pytest.raises(TypeError, match="not JSON serialisable: object"):
        write_json_atomic(path, {"v": object()})
    assert json.loads(path.read_text()) == {"v": 1} and _leftovers(tmp_path) == []

    with pytest.raises(RuntimeError, match="disk full"), atomic_path(path) as tmp:
        tmp.write_text("half a fil")
        assert json.loads(path.read_text()) == {"v": 1}  # readers still see the old file while it is written
        raise RuntimeError("disk full")
    assert json.loads(path.read_text()) == {"v": 1} and _leftovers(tmp_path) == []


def test_a_failed_folder_write_is_removed_too(tmp_path):
    with pytest.raises(KeyboardInterrupt), atomic_path(tmp_path / "run") as tmp:
        (tmp / "a").mkdir(parents=True)
        (tmp / "a" / "b.txt").write_text("x")
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_atomic_bytes_and_text_replace_the_file(tmp_path):
    path = tmp_path / "f.bin"
    write_bytes_atomic(path, b"\x00\x01")
    write_text_atomic(path, "héllo")
    assert path.read_bytes() == "héllo".encode() and _leftovers(tmp_path) == []
    with atomic_path(path) as tmp:
        assert tmp.parent == path.parent and tmp.name.startswith(".f.bin.") and str(os.getpid()) in tmp.name
        tmp.write_bytes(b"new")
    assert path.read_bytes() == b"new"


def test_importing_common_imports_nothing_heavy():
    heavy = ("numpy", "torch", "h5py", "mujoco", "robosuite", "libero")
    code = f"import sys, tempovla.common; print(','.join(m for m in {heavy!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == ""


# ------------------------------------------------------------------------------------------------------ config bounds
def test_check_at_least_names_the_first_field_below_its_minimum_and_passes_unset_ones():
    from types import SimpleNamespace

    cfg = SimpleNamespace(workers=0, steps=-1, budget=None)
    check_at_least(cfg, budget=1)  # None: not set
    with pytest.raises(ValueError, match=r"^workers must be >= 1, got 0$"):
        check_at_least(cfg, workers=1, steps=0)
    with pytest.raises(ValueError, match=r"^steps must be >= 0, got -1$"):
        check_at_least(cfg, steps=0, workers=1)
    from tempovla.control.rollout import RolloutConfig

    with pytest.raises(ValueError, match=r"^settle_steps must be >= 0, got -2$"):
        RolloutConfig(settle_steps=-2)


def _safetensors_bytes(tensors: dict, order: list) -> bytes:
    """A safetensors file by hand, its header listing the tensors in ``order`` and the data laid out in that order."""
    import struct

    header, blobs, offset = {}, [], 0
    for name in order:
        dtype, shape, raw = tensors[name]
        header[name] = {"dtype": dtype, "shape": shape, "data_offsets": [offset, offset + len(raw)]}
        blobs.append(raw)
        offset += len(raw)
    header["__metadata__"] = {"format": "pt"}
    text = json.dumps(header).encode()
    return struct.pack("<Q", len(text)) + text + b"".join(blobs)


def test_weights_fingerprint_ignores_header_order_and_sees_every_byte(tmp_path):
    from tempovla.common import weights_fingerprint

    tensors = {
        "a.weight": ("F32", [2, 3], np.arange(6, dtype=np.float32).tobytes()),
        "b.bias": ("BF16", [4], bytes(range(8))),  # bfloat16: no numpy dtype, still fingerprinted
    }
    one, two = tmp_path / "one.safetensors", tmp_path / "two.safetensors"
    one.write_bytes(_safetensors_bytes(tensors, ["a.weight", "b.bias"]))
    two.write_bytes(_safetensors_bytes(tensors, ["b.bias", "a.weight"]))
    assert one.read_bytes() != two.read_bytes()
    assert weights_fingerprint(one) == weights_fingerprint(two)
    assert len(weights_fingerprint(one)) == 16
    changed = dict(tensors, **{"b.bias": ("BF16", [4], bytes(range(1, 9)))})
    two.write_bytes(_safetensors_bytes(changed, ["a.weight", "b.bias"]))
    assert weights_fingerprint(one) != weights_fingerprint(two)
    renamed = {"a.weight2": tensors["a.weight"], "b.bias": tensors["b.bias"]}
    two.write_bytes(_safetensors_bytes(renamed, ["a.weight2", "b.bias"]))
    assert weights_fingerprint(one) != weights_fingerprint(two)
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x05\x00")
    with pytest.raises(ValueError, match=r"bad.safetensors: not a readable safetensors file"):
        weights_fingerprint(bad)


def test_config_from_args_takes_the_fields_a_command_has_and_refuses_an_unknown_one():
    import argparse
    from dataclasses import dataclass

    from tempovla.common import config_from_args

    @dataclass(frozen=True)
    class Cfg:
        suite: str
        workers: int = 1
        seed: int = 0

    args = argparse.Namespace(suite="libero_object", workers=2, no_progress=True)
    assert config_from_args(Cfg, args) == Cfg("libero_object", 2, 0)
    assert config_from_args(Cfg, args, suite="libero_10", seed=3) == Cfg("libero_10", 2, 3)
    with pytest.raises(TypeError, match="Cfg has no field 'suites'"):
        config_from_args(Cfg, args, suites="x")
