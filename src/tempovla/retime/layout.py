"""What each dimension of an action vector means.

An :class:`ActionLayout` is a frozen description of an action vector as a tuple of :class:`Part` objects. Re-timing
needs it because different kinds of action dimensions are re-timed differently:

* additive increments (``translation``, axis-angle ``rotation``, ``joint_velocity``) are merged and split by summation,
  exactly as in the TempoVLA paper;
* non-additive rotation increments (unit quaternions, rotation matrices, 6D, Euler angles) are mapped to so(3),
  re-timed there and mapped back;
* absolute targets (``abs_position``, ``abs_joint``, ``abs_rotation``) are re-timed by interpolating along the path
  (SLERP for orientations), so the sequence of poses visited is kept;
* ``gripper`` dimensions are copied discretely, never averaged, and a gripper switch is a hard segment boundary.

Each part belongs to an ``arm`` (0 for single-arm robots) so that bimanual data is segmented per arm.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from tempovla.common import did_you_mean

#: Part kinds whose values add up when consecutive actions are composed.
ADDITIVE_KINDS = ("translation", "rotation", "joint_velocity")
#: Part kinds that are targets to reach rather than increments.
ABSOLUTE_KINDS = ("abs_position", "abs_rotation", "abs_joint")
PART_KINDS = (*ADDITIVE_KINDS, *ABSOLUTE_KINDS, "gripper")

#: Width of each rotation representation.
ROTATION_WIDTHS = {"axis_angle": 3, "quat_xyzw": 4, "quat_wxyz": 4, "matrix": 9, "rot6d": 6, "euler_xyz": 3}


@dataclass(frozen=True)
class Part:
    """A contiguous slice ``[start, stop)`` of the action vector with one meaning.

    Args:
        kind: one of :data:`PART_KINDS`.
        start: first column.
        stop: one past the last column.
        arm: which arm (kinematic group) the part drives; parts of one arm are segmented together.
        rotation: representation of a ``rotation`` / ``abs_rotation`` part, one of :data:`ROTATION_WIDTHS`.
    """

    kind: str
    start: int
    stop: int
    arm: int = 0
    rotation: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in PART_KINDS:
            raise ValueError(f"unknown part kind {self.kind!r}; expected one of {', '.join(PART_KINDS)}")
        if not 0 <= self.start < self.stop:
            raise ValueError(f"part {self.kind!r} has an empty or negative slice [{self.start}, {self.stop})")
        if self.kind in ("rotation", "abs_rotation"):
            rep = self.rotation or "axis_angle"
            if rep not in ROTATION_WIDTHS:
                raise ValueError(
                    f"unknown rotation representation {rep!r}; expected one of {', '.join(ROTATION_WIDTHS)}"
                )
            if self.width != ROTATION_WIDTHS[rep]:
                raise ValueError(f"a {rep} rotation needs {ROTATION_WIDTHS[rep]} columns, part has {self.width}")
            object.__setattr__(self, "rotation", rep)
        elif self.rotation is not None:
            raise ValueError(f"part kind {self.kind!r} takes no rotation representation (got {self.rotation!r})")
        if self.kind in ("translation", "abs_position") and self.width != 3:
            raise ValueError(f"a {self.kind} part needs 3 columns, got {self.width}")

    @property
    def width(self) -> int:
        return self.stop - self.start

    @property
    def cols(self) -> slice:
        return slice(self.start, self.stop)


@dataclass(frozen=True)
class ActionLayout:
    """A full description of an action vector: its parts cover every column exactly once.

    Use :meth:`preset` for the common robots, or build one from parts::

        ActionLayout("my_arm", (Part("translation", 0, 3), Part("rotation", 3, 7, rotation="quat_xyzw"),
                                Part("gripper", 7, 8)))
    """

    name: str
    parts: tuple[Part, ...]
    dim: int = field(init=False)

    def __post_init__(self) -> None:
        if not self.parts:
            raise ValueError(f"layout {self.name!r} has no parts")
        ordered = sorted(self.parts, key=lambda p: p.start)
        cursor = 0
        for part in ordered:
            if part.start != cursor:
                what = (
                    "overlaps the previous part"
                    if part.start < cursor
                    else f"leaves columns {cursor}..{part.start - 1} undescribed"
                )
                raise ValueError(f"layout {self.name!r}: part {part.kind!r} at column {part.start} {what}")
            cursor = part.stop
        object.__setattr__(self, "parts", tuple(ordered))
        object.__setattr__(self, "dim", cursor)

    # ------------------------------------------------------------------------------------------------------- queries
    @property
    def arms(self) -> tuple[int, ...]:
        return tuple(sorted({p.arm for p in self.parts}))

    def parts_of(self, kind: str, arm: int | None = None) -> tuple[Part, ...]:
        return tuple(p for p in self.parts if p.kind == kind and (arm is None or p.arm == arm))

    @property
    def gripper_columns(self) -> tuple[int, ...]:
        return tuple(c for p in self.parts_of("gripper") for c in range(p.start, p.stop))

    # ------------------------------------------------------------------------------------------------------- presets
    @staticmethod
    def preset(name: str) -> ActionLayout:
        """Return a named layout; a typo gets a "did you mean" suggestion."""
        try:
            return _PRESETS[name]
        except KeyError:
            hint = did_you_mean(name, _PRESETS)
            raise ValueError(f"unknown action layout {name!r}{hint}; presets: {', '.join(sorted(_PRESETS))}") from None

    @staticmethod
    def preset_names() -> tuple[str, ...]:
        return tuple(sorted(_PRESETS))


def _eef_arm(offset: int, arm: int, gripper: bool = True) -> tuple[Part, ...]:
    parts = (Part("translation", offset, offset + 3, arm), Part("rotation", offset + 3, offset + 6, arm))
    return (*parts, Part("gripper", offset + 6, offset + 7, arm)) if gripper else parts


_PRESETS: dict[str, ActionLayout] = {
    # LIBERO / robosuite OSC_POSE delta: dx dy dz, axis-angle increment, gripper -1 open / +1 close.
    "libero": ActionLayout("libero", _eef_arm(0, 0)),
    # robosuite TwoArmHandover teleoperation: two such arms side by side.
    "bimanual_eef": ActionLayout("bimanual_eef", _eef_arm(0, 0) + _eef_arm(7, 1)),
    # The paper's real Franka: 7 joint velocities + gripper.
    "joint_velocity": ActionLayout("joint_velocity", (Part("joint_velocity", 0, 7), Part("gripper", 7, 8))),
    # robosuite Wipe: OSC_POSE delta with no gripper.
    "eef_delta_no_gripper": ActionLayout("eef_delta_no_gripper", _eef_arm(0, 0, gripper=False)),
    # Quaternion rotation increments (x, y, z, w), as some teleoperation stacks record them.
    "eef_delta_quat": ActionLayout(
        "eef_delta_quat",
        (Part("translation", 0, 3), Part("rotation", 3, 7, rotation="quat_xyzw"), Part("gripper", 7, 8)),
    ),
    # Absolute end-effector pose targets: position + unit quaternion (x, y, z, w) + gripper.
    "eef_absolute_quat": ActionLayout(
        "eef_absolute_quat",
        (Part("abs_position", 0, 3), Part("abs_rotation", 3, 7, rotation="quat_xyzw"), Part("gripper", 7, 8)),
    ),
    # Absolute joint-position targets (7 joints) + gripper, as in ALOHA-style or joint-position controllers.
    "joint_position": ActionLayout("joint_position", (Part("abs_joint", 0, 7), Part("gripper", 7, 8))),
}
