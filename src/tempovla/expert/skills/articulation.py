"""The joint of a drawer, door or knob as the skills see it, and the hand motions they share: driving a joint,
lining the fingers up, retreating.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tempovla.expert.geometry import R_DOWN, UPRIGHT, Grasp, rot_z, rotvec_of, unit
from tempovla.expert.planner import HINGE, SLIDE, joint_types


@dataclass(frozen=True)
class ArticulationTuning:
    """How the shared hand motions of the joint skills drive, turn in place and retreat (m, rad, steps)."""

    drive_speed: float = 0.6  # speed scale of a drive toward a moving target
    drive_steps: int = 150  # a drive's step budget
    drive_stall: int = 15  # a drive stops after this many steps without motion: a person stops when it stops giving
    drive_still: float = 0.0015  # a hand moving less than this in a step is not moving
    drive_noise: float = 0.4  # command-noise scale of a drive
    align_steps: int = 40  # step budget of a turn in place
    align_tol: float = 0.12  # rad: a turn in place ends this near the orientation asked for
    align_turn: float = 0.35  # the rotation command of a turn in place under the pace's dead band
    align_hold_gain: float = 0.05  # m per unit of translation command holding the hand in place while it turns
    align_hold_cap: float = 0.3  # the largest such translation command
    retreat: float = 0.06  # how far a retreat goes along its direction
    retreat_up: float = 0.05  # and up
    retreat_tol: float = 0.015  # tolerance of a retreat
    retreat_steps: int = 40  # its step budget


#: How the joint skills' shared motions go.
ARTICULATION = ArticulationTuning()


@dataclass(frozen=True)
class Articulation:
    """One joint of a drawer, door or knob, as the skills see it (world frame, read when the skill starts)."""

    joint: str
    qpos_addr: int
    body: int
    axis: np.ndarray  # (3,) world joint axis
    anchor: np.ndarray  # (3,) world point on the axis
    q: float  # current position
    q_open: float  # the range end where LIBERO calls it open (or on)
    q_close: float  # the range end where LIBERO calls it closed (or off)


class ArticulationSkill:
    """Joint helpers of the drawer, door and knob skills (a mixin of :class:`~tempovla.expert.skills.SkillExpert`)."""

    def articulation(self, name: str) -> Articulation:
        """The joint of a drawer site or a door / knob fixture, with the range ends LIBERO calls open and closed."""
        raw, model = self.env.raw, self.env.sim.model
        owner = raw.object_sites_dict.get(name)
        fixture = raw.get_object(owner.parent_name) if owner is not None else raw.get_object(name)
        joints = getattr(owner if owner is not None else fixture, "joints", None) or []
        joints = [j for j in joints if joint_types(self.env, [j])[0] in (SLIDE, HINGE)]
        joint = joints[0]
        jid = model.joint_name2id(joint)
        lo, hi = (float(x) for x in model.jnt_range[jid])
        addr = int(model.jnt_qposadr[jid])
        if callable(getattr(fixture, "turn_on", None)):
            q_open = hi if fixture.turn_on(hi) else lo
        else:
            q_open = lo if fixture.is_open(lo) else hi
        q_close = hi if q_open == lo else lo
        return Articulation(
            joint=joint,
            qpos_addr=addr,
            body=int(model.jnt_bodyid[jid]),
            axis=np.array(self.scene.d.xaxis[jid]),
            anchor=np.array(self.scene.d.xanchor[jid]),
            q=float(self.scene.d.qpos[addr]),
            q_open=q_open,
            q_close=q_close,
        )

    def _q(self, art: Articulation) -> float:
        return float(self.scene.d.qpos[art.qpos_addr])

    def _geoms(self, body: int) -> list[int]:
        m = self.scene.m
        return [
            g for g in range(m.ngeom) if int(m.geom_bodyid[g]) == body and (m.geom_contype[g] or m.geom_conaffinity[g])
        ]

    def _body_box(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        return self.scene.box(self.env.sim.model.body_id2name(body))

    def _drive(
        self,
        target: Callable[[], np.ndarray],
        done: Callable[[], bool],
        *,
        scale: float = ARTICULATION.drive_speed,
        max_steps: int = ARTICULATION.drive_steps,
        stall: int = ARTICULATION.drive_stall,
        grasp: Grasp = UPRIGHT,
    ) -> None:
        """Move toward a target that may move with the world (a door, a pushed object), the hand held as ``grasp``
        turns it, until ``done`` holds, the budget is spent or nothing has moved for ``stall`` steps: a person
        pushing stops when it stops giving."""
        last, still = None, 0
        for k in range(max_steps):
            if done():
                return
            pos, _ = self.env.eef_pose()
            err = target() - pos
            dist = float(np.linalg.norm(err))
            if last is not None and float(np.linalg.norm(pos - last)) < ARTICULATION.drive_still:
                still += 1
                if still > stall:
                    return
            else:
                still = 0
            last = pos
            mag = self.pace.speed(k, dist, scale=scale)
            noise = self.pace.trans_noise(mag) * ARTICULATION.drive_noise
            rot = self._rot_cmd(self._down(), grasp) + self.pace.rot_noise(mag)
            self._act(np.concatenate([err / max(dist, 1e-9) * mag + noise, rot, [self.gripper]]))

    def _down(self) -> np.ndarray:
        return rot_z(self.yaw) @ R_DOWN

    def _align(
        self,
        max_steps: int = ARTICULATION.align_steps,
        tol: float = ARTICULATION.align_tol,
        grasp: Grasp = UPRIGHT,
    ) -> None:
        """Turn the hand in place until its orientation is within ``tol`` rad of the one asked for, as ``grasp``
        turns the top-down one."""
        hold_at, _ = self.env.eef_pose()
        for _ in range(max_steps):
            pos, r = self.env.eef_pose()
            # checked against what the commands turn to, not the untilted orientation: a top-down hand asked to lean
            # would count as aligned and return without a step
            want = grasp.orientation(self._down())
            if float(np.linalg.norm(rotvec_of(want @ r.T))) < tol:
                return
            rot = self._rot_cmd(self._down(), grasp)
            if not rot.any():
                rot = ARTICULATION.align_turn * unit(rotvec_of(want @ r.T))
            cap = ARTICULATION.align_hold_cap
            hold = np.clip((hold_at - pos) / ARTICULATION.align_hold_gain, -cap, cap)
            self._act(np.concatenate([hold, rot, [self.gripper]]))

    def _retreat(
        self,
        direction: np.ndarray,
        dist: float = ARTICULATION.retreat,
        up: float = ARTICULATION.retreat_up,
        grasp: Grasp = UPRIGHT,
    ) -> None:
        """Move ``dist`` along ``direction`` and ``up`` upward from where the hand is, held as ``grasp`` turns it."""
        pos, _ = self.env.eef_pose()
        away = pos + direction * dist + np.array([0.0, 0.0, up])
        self.move(away, tol=ARTICULATION.retreat_tol, max_steps=ARTICULATION.retreat_steps, grasp=grasp)
