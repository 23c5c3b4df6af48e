"""The joint of a drawer, door or knob as the skills see it, and the hand motions they share: driving a joint,
lining the fingers up, retreating.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tempovla.expert.geometry import rotvec_of, unit
from tempovla.expert.planner import HINGE, SLIDE, joint_types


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
        scale: float = 0.6,
        max_steps: int = 150,
        stall: int = 15,
    ) -> None:
        """Move toward a target that may move with the world (a door, a pushed object) until ``done`` holds, the
        budget is spent or nothing has moved for ``stall`` steps: a person pushing stops when it stops giving."""
        last, still = None, 0
        for k in range(max_steps):
            if done():
                return
            pos, _ = self.env.eef_pose()
            err = target() - pos
            dist = float(np.linalg.norm(err))
            if last is not None and float(np.linalg.norm(pos - last)) < 0.0015:
                still += 1
                if still > stall:
                    return
            else:
                still = 0
            last = pos
            mag = self.pace.speed(k, dist, scale=scale)
            noise = self.pace.trans_noise(mag) * 0.4
            rot = self._rot_cmd(self._down()) + self.pace.rot_noise(mag)
            self._act(np.concatenate([err / max(dist, 1e-9) * mag + noise, rot, [self.gripper]]))

    def _down(self) -> np.ndarray:
        from tempovla.expert.geometry import R_DOWN, rot_z

        return rot_z(self.yaw) @ R_DOWN

    def _align(self, max_steps: int = 40, tol: float = 0.12) -> None:
        """Turn the hand in place until its orientation is within ``tol`` rad of the one asked for."""
        hold_at, _ = self.env.eef_pose()
        for _ in range(max_steps):
            pos, r = self.env.eef_pose()
            # what the commands turn to: checked against the untilted orientation, a top-down hand asked to lean
            # counted as aligned and returned without a step
            want = self.commanded_orientation(self._down())
            if float(np.linalg.norm(rotvec_of(want @ r.T))) < tol:
                return
            rot = self._rot_cmd(self._down())
            if not rot.any():
                rot = 0.35 * unit(rotvec_of(want @ r.T))
            self._act(np.concatenate([np.clip((hold_at - pos) / 0.05, -0.3, 0.3), rot, [self.gripper]]))

    def _retreat(self, direction: np.ndarray, dist: float = 0.06, up: float = 0.05) -> None:
        pos, _ = self.env.eef_pose()
        self.move(pos + direction * dist + np.array([0.0, 0.0, up]), tol=0.015, max_steps=40)
