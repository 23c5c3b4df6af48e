"""What the experts read of a live LIBERO scene: bodies, collision boxes, sites and the task's goal predicates."""

from __future__ import annotations

import numpy as np

from tempovla.expert.geometry import top_knob
from tempovla.sim.env import LiberoEnv


class Scene:
    """Geometry queries on the live simulation: world boxes of bodies, site positions, gripper opening."""

    def __init__(self, env: LiberoEnv) -> None:
        self.env = env
        self.m = env.sim.model._model
        self.d = env.sim.data._data

    def _descendants(self, root: int) -> set[int]:
        out = {root}
        for b in range(self.m.nbody):
            p = b
            while p > 0:
                if p == root:
                    out.add(b)
                    break
                p = int(self.m.body_parentid[p])
        return out

    def body_id(self, name: str) -> int:
        ids = self.env.raw.obj_body_id
        if name in ids:
            return int(ids[name])
        return int(self.env.sim.model.body_name2id(name))

    def collision_geoms(self, name: str) -> list[int]:
        """The collision geoms of a body and its children (visual-only meshes left out)."""
        bodies = self._descendants(self.body_id(name))
        return [
            g
            for g in range(self.m.ngeom)
            if int(self.m.geom_bodyid[g]) in bodies and (self.m.geom_contype[g] or self.m.geom_conaffinity[g])
        ]

    def geom_boxes(self, name: str) -> list[tuple[np.ndarray, np.ndarray]]:
        """World axis-aligned boxes ``(lo, hi)`` of each of a body's collision geoms (children included)."""
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
        out = []
        for g in self.collision_geoms(name):
            c, h = self.m.geom_aabb[g, :3], self.m.geom_aabb[g, 3:]
            w = (corners * h + c) @ self.d.geom_xmat[g].reshape(3, 3).T + self.d.geom_xpos[g]
            out.append((w.min(0), w.max(0)))
        return out

    def box(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned box ``(lo, hi)`` of a body's collision geoms (children included)."""
        boxes = self.geom_boxes(name)
        if not boxes:
            p = self.d.xpos[self.body_id(name)]
            return p - 0.02, p + 0.02
        return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)

    def top_width(self, name: str, depth: float) -> float:
        """The wider horizontal extent (m) of what of a body reaches within ``depth`` of its top: a wine bottle's
        neck (1.4 cm) over its 4.4-cm body, a moka pot's whole 6-cm body under its lid."""
        boxes = self.geom_boxes(name)
        if not boxes:
            return 0.04
        top = max(float(b[1][2]) for b in boxes)
        upper = [b for b in boxes if float(b[1][2]) > top - depth]
        lo, hi = np.min([b[0] for b in upper], axis=0), np.max([b[1] for b in upper], axis=0)
        return float(np.max(hi[:2] - lo[:2]))

    def knob(self, name: str) -> tuple[np.ndarray, float] | None:
        """The knob on top of a body (:func:`top_knob` of its collision geoms' boxes), or None."""
        return top_knob(self.geom_boxes(name))

    def local_extent(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Horizontal half extents of a body's collision geoms along its own x and y axes, and those axes in world."""
        bid = self.body_id(name)
        rb = self.d.xmat[bid].reshape(3, 3)
        pb = self.d.xpos[bid]
        pts = []
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
        for g in self.collision_geoms(name):
            c, h = self.m.geom_aabb[g, :3], self.m.geom_aabb[g, 3:]
            w = (corners * h + c) @ self.d.geom_xmat[g].reshape(3, 3).T + self.d.geom_xpos[g]
            pts.append((w - pb) @ rb)
        if not pts:
            return np.array([0.02, 0.02]), np.eye(3)[:, :2]
        local = np.concatenate(pts)
        half = (local.max(0) - local.min(0)) / 2.0
        # object meshes are often modelled lying down (body y = world up): keep the two most horizontal body axes
        horizontal = np.argsort(np.abs(rb[2, :]))[:2]
        return half[horizontal], rb[:, horizontal]

    def cup_centre(self, name: str) -> np.ndarray:
        """Horizontal centre of a mug's cup: the per-axis median of its collision geoms' centres. A mug's wall is a
        ring of many small geoms and its handle a few, so the median sits on the cup's axis where the box centre
        (and often the body origin) is pulled toward the handle."""
        centres = [self.d.geom_xpos[g][:2] for g in self.collision_geoms(name)]
        if not centres:
            return np.array(self.d.xpos[self.body_id(name)][:2])
        return np.median(np.asarray(centres), axis=0)

    def site_pos(self, name: str) -> np.ndarray:
        return np.array(self.env.sim.data.get_site_xpos(name))

    def pos(self, name: str) -> np.ndarray:
        return np.array(self.d.xpos[self.body_id(name)])

    def gripper_width(self) -> float:
        q = self.env.sim.data.qpos[self.env.raw.robots[0]._ref_gripper_joint_pos_indexes]
        return float(abs(q[0]) + abs(q[1]))


def goal_predicates(env: LiberoEnv) -> list[list[str]]:
    """The task's goal as a list of predicates, e.g. ``[["in", "alphabet_soup_1", "basket_1_contain_region"]]``."""
    return [list(map(str, p)) for p in env.raw.parsed_problem["goal_state"]]
