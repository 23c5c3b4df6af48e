"""Rotation representations to and from so(3) (axis-angle vectors), in plain numpy.

Every function is vectorised over leading axes. Quaternions are unit, scalar-last ``(x, y, z, w)`` unless the name says
``wxyz``; rotation matrices act on column vectors; 6D is the first two matrix columns, concatenated (Zhou et al. 2019);
Euler ``xyz`` is extrinsic x, then y, then z, i.e. ``R = Rz(c) @ Ry(b) @ Rx(a)``.
"""

from __future__ import annotations

import numpy as np

#: How far a quaternion norm or a matrix's orthonormality may drift before the input is rejected.
UNIT_TOLERANCE = 1e-3


def _norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("...i,...i->...", x, x))


def rotvec_to_quat(rotvec: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle -> (..., 4) unit quaternion (x, y, z, w)."""
    angle = _norm(rotvec)
    half = 0.5 * angle
    # sin(half)/angle -> 1/2 as angle -> 0; the Taylor form keeps full precision for tiny angles.
    small = angle < 1e-6
    scale = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / np.where(small, 1.0, angle))
    return np.concatenate([rotvec * scale[..., None], np.cos(half)[..., None]], axis=-1)


def quat_to_rotvec(quat: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternion (x, y, z, w) -> (..., 3) axis-angle with angle in [0, pi]."""
    quat = np.where(quat[..., 3:4] < 0, -quat, quat)  # the shorter of the two equivalent rotations
    xyz, w = quat[..., :3], quat[..., 3]
    s = _norm(xyz)
    angle = 2.0 * np.arctan2(s, w)
    small = s < 1e-6
    # angle / sin(angle/2) -> 2 / w as s -> 0.
    scale = np.where(small, 2.0 / np.where(small, w, 1.0), angle / np.where(small, 1.0, s))
    return xyz * scale[..., None]


def matrix_to_quat(mat: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrix -> (..., 4) unit quaternion (x, y, z, w), by Shepperd's stable branch choice."""
    m = mat
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cand = np.stack(
        [
            np.stack(
                [
                    1 + 2 * m[..., 0, 0] - tr,
                    m[..., 0, 1] + m[..., 1, 0],
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 2, 1] - m[..., 1, 2],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 0, 1] + m[..., 1, 0],
                    1 + 2 * m[..., 1, 1] - tr,
                    m[..., 1, 2] + m[..., 2, 1],
                    m[..., 0, 2] - m[..., 2, 0],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 1, 2] + m[..., 2, 1],
                    1 + 2 * m[..., 2, 2] - tr,
                    m[..., 1, 0] - m[..., 0, 1],
                ],
                -1,
            ),
            np.stack(
                [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1], 1 + tr], -1
            ),
        ],
        axis=-2,
    )  # (..., 4 branches, 4): branch i is 4*q_i*q scaled; pick the one with the largest diagonal term.
    diag = np.stack([m[..., 0, 0], m[..., 1, 1], m[..., 2, 2], tr], -1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    return q / _norm(q)[..., None]


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternion (x, y, z, w) -> (..., 3, 3) rotation matrix."""
    x, y, z, w = np.moveaxis(quat, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def rot6d_to_matrix(r6: np.ndarray) -> np.ndarray:
    """(..., 6) first two columns -> (..., 3, 3), Gram-Schmidt orthonormalised."""
    a, b = r6[..., :3], r6[..., 3:]
    c1 = a / _norm(a)[..., None]
    b = b - np.einsum("...i,...i->...", c1, b)[..., None] * c1
    c2 = b / _norm(b)[..., None]
    c3 = np.cross(c1, c2)
    return np.stack([c1, c2, c3], axis=-1)


def matrix_to_rot6d(mat: np.ndarray) -> np.ndarray:
    return np.concatenate([mat[..., :, 0], mat[..., :, 1]], axis=-1)


def euler_xyz_to_matrix(euler: np.ndarray) -> np.ndarray:
    a, b, c = np.moveaxis(euler, -1, 0)
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    return np.stack(
        [
            np.stack([cb * cc, sa * sb * cc - ca * sc, ca * sb * cc + sa * sc], -1),
            np.stack([cb * sc, sa * sb * sc + ca * cc, ca * sb * sc - sa * cc], -1),
            np.stack([-sb, sa * cb, ca * cb], -1),
        ],
        axis=-2,
    )


def matrix_to_euler_xyz(mat: np.ndarray) -> np.ndarray:
    b = -np.arcsin(np.clip(mat[..., 2, 0], -1.0, 1.0))
    a = np.arctan2(mat[..., 2, 1], mat[..., 2, 2])
    c = np.arctan2(mat[..., 1, 0], mat[..., 0, 0])
    return np.stack([a, b, c], -1)


# ------------------------------------------------------------------------------------------ representation dispatch
def to_quat(values: np.ndarray, rep: str) -> np.ndarray:
    """(N, width) rotations in representation ``rep`` -> (N, 4) unit quaternions (x, y, z, w)."""
    if rep == "axis_angle":
        return rotvec_to_quat(values)
    if rep == "quat_xyzw":
        return values / _norm(values)[..., None]
    if rep == "quat_wxyz":
        q = values[..., [1, 2, 3, 0]]
        return q / _norm(q)[..., None]
    if rep == "matrix":
        return matrix_to_quat(values.reshape(*values.shape[:-1], 3, 3))
    if rep == "rot6d":
        return matrix_to_quat(rot6d_to_matrix(values))
    if rep == "euler_xyz":
        return matrix_to_quat(euler_xyz_to_matrix(values))
    raise ValueError(f"unknown rotation representation {rep!r}")


def from_quat(quat: np.ndarray, rep: str) -> np.ndarray:
    """(N, 4) unit quaternions -> (N, width) in representation ``rep``."""
    if rep == "axis_angle":
        return quat_to_rotvec(quat)
    if rep == "quat_xyzw":
        return quat
    if rep == "quat_wxyz":
        return quat[..., [3, 0, 1, 2]]
    mat = quat_to_matrix(quat)
    if rep == "matrix":
        return mat.reshape(*mat.shape[:-2], 9)
    if rep == "rot6d":
        return matrix_to_rot6d(mat)
    if rep == "euler_xyz":
        return matrix_to_euler_xyz(mat)
    raise ValueError(f"unknown rotation representation {rep!r}")


def to_rotvec(values: np.ndarray, rep: str) -> np.ndarray:
    return values if rep == "axis_angle" else quat_to_rotvec(to_quat(values, rep))


def from_rotvec(rotvec: np.ndarray, rep: str) -> np.ndarray:
    return rotvec if rep == "axis_angle" else from_quat(rotvec_to_quat(rotvec), rep)


def check_rotation(values: np.ndarray, rep: str, what: str) -> None:
    """Raise ``ValueError`` if quaternions are not unit or matrices not orthonormal beyond :data:`UNIT_TOLERANCE`."""
    if rep in ("quat_xyzw", "quat_wxyz"):
        err = np.abs(_norm(values) - 1.0)
        if err.size and err.max() > UNIT_TOLERANCE:
            i = int(np.argmax(err))
            raise ValueError(f"{what}: quaternion at step {i} has norm {_norm(values)[i]:.6g}, expected 1")
    elif rep == "matrix":
        m = values.reshape(-1, 3, 3)
        err = np.abs(np.einsum("nji,njk->nik", m, m) - np.eye(3)).max(axis=(1, 2))
        det = np.linalg.det(m) if len(m) else np.ones(0)
        bad = (err > UNIT_TOLERANCE) | (det < 0)
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(
                f"{what}: rotation matrix at step {i} is not orthonormal (|R^T R - I| = {err[i]:.3g}, "
                f"det = {det[i]:.3g})"
            )


def slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation between unit quaternions, (N, 4), (N, 4), (N,) -> (N, 4)."""
    dot = np.einsum("ni,ni->n", q0, q1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)  # shortest arc
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    near = theta < 1e-6
    sin_t = np.where(near, 1.0, np.sin(theta))
    a = np.where(near, 1.0 - w, np.sin((1.0 - w) * theta) / sin_t)
    b = np.where(near, w, np.sin(w * theta) / sin_t)
    out = a[:, None] * q0 + b[:, None] * q1
    return out / _norm(out)[:, None]
