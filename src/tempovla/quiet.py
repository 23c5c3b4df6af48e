"""Third-party noise, silenced on request: robosuite's macro warnings, LIBERO's ``[info]`` lines, their Python warnings.

The ``tempovla`` command asks for it (``--verbose`` shows everything again): it sets ``TEMPOVLA_QUIET=1`` in its own
environment, which every worker and child process it starts inherits, and each process that builds a LIBERO suite
honours it (:func:`tempovla.sim.env.configure_libero` calls :func:`silence_if_requested`). A library user keeps
Python's default behaviour unless they set the variable or call :func:`silence_third_party` themselves.
Standard library only; nothing here imports the packages it quiets.
"""

from __future__ import annotations

import contextlib
import io
import logging
import warnings
from collections.abc import Iterator

from tempovla.common import env_flag

#: The environment variable that asks for quiet (any value but empty or ``0``).
QUIET_ENV = "TEMPOVLA_QUIET"
#: Packages whose Python warnings are ignored when quiet.
NOISY_PACKAGES = ("robosuite", "libero", "robomimic", "bddl", "mujoco", "gym", "gymnasium")
#: robosuite logs through this logger, with its own console handler (its macro warnings come at import).
ROBOSUITE_LOGGER = "robosuite_logs"


def quiet_requested() -> bool:
    """True when ``$TEMPOVLA_QUIET`` asks for quiet."""
    return env_flag(QUIET_ENV)


def silence_third_party() -> None:
    """Quiet the simulator stack in this process: robosuite's logger shows errors only, the noisy packages' Python
    warnings are ignored. Idempotent; takes effect for imports that come after it too (robosuite never sets its
    logger's own level, so the level set here survives its import)."""
    logging.getLogger(ROBOSUITE_LOGGER).setLevel(logging.ERROR)
    pattern = r"(" + "|".join(NOISY_PACKAGES) + r")(\.|\Z)"
    warnings.filterwarnings("ignore", module=pattern)


def silence_if_requested() -> bool:
    """:func:`silence_third_party` when :func:`quiet_requested`; returns whether it did."""
    if quiet_requested():
        silence_third_party()
        return True
    return False


@contextlib.contextmanager
def third_party_stdout() -> Iterator[None]:
    """Around a third-party call that prints chatter on stdout (LIBERO's ``[info]`` lines when it builds a suite):
    the prints are dropped when quiet was requested, and pass through otherwise."""
    if not quiet_requested():
        yield
        return
    with contextlib.redirect_stdout(io.StringIO()):
        yield
