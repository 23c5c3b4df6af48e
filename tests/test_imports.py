import subprocess
import sys

HEAVY = ("torch", "mujoco", "robosuite", "libero", "h5py", "matplotlib")


def test_core_imports_numpy_only():
    code = f"import sys, tempovla, tempovla.retime; print(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == ""


def test_cli_help_does_not_import_heavy_extras():
    code = (
        "import sys; from tempovla.cli import build_parser; build_parser(); "
        "print(','.join(m for m in ('torch', 'mujoco', 'robosuite', 'libero') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == ""


def test_the_input_convention_adapters_and_the_evaluator_import_without_torch():
    """torch loads when a policy does, not when an evaluation, a served client or the convention is imported."""
    mods = "tempovla.policy.transforms, tempovla.policy.adapter, tempovla.policy.data_facts, tempovla.eval.evaluate"
    code = f"import sys, {mods}; print(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == ""
