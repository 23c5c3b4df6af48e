import numpy as np
import pytest

from tempovla.retime import rotations as R


@pytest.fixture
def rotvecs():
    rng = np.random.default_rng(0)
    axis = rng.normal(size=(200, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.uniform(0, np.pi - 1e-3, size=200)
    angle[:10] = np.logspace(-12, -3, 10)  # tiny angles, where naive formulas lose precision
    return axis * angle[:, None]


@pytest.mark.parametrize("rep", ["axis_angle", "quat_xyzw", "quat_wxyz", "matrix", "rot6d", "euler_xyz"])
def test_round_trip_through_every_representation(rotvecs, rep):
    back = R.to_rotvec(R.from_rotvec(rotvecs, rep), rep)
    np.testing.assert_allclose(back, rotvecs, atol=1e-9)


def test_quaternion_matches_closed_form():
    q = R.rotvec_to_quat(np.array([[0.0, 0.0, np.pi / 2]]))
    np.testing.assert_allclose(q, [[0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]], atol=1e-15)
    m = R.quat_to_matrix(q)[0]
    np.testing.assert_allclose(m @ [1.0, 0, 0], [0, 1.0, 0], atol=1e-15)


def test_slerp_endpoints_and_midpoint():
    q0 = R.rotvec_to_quat(np.zeros((1, 3)))
    q1 = R.rotvec_to_quat(np.array([[0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(R.slerp(q0, q1, np.array([0.0])), q0, atol=1e-15)
    np.testing.assert_allclose(R.slerp(q0, q1, np.array([1.0])), q1, atol=1e-15)
    mid = R.quat_to_rotvec(R.slerp(q0, q1, np.array([0.5])))
    np.testing.assert_allclose(mid, [[0, 0, 0.5]], atol=1e-14)


def test_non_unit_quaternion_and_non_orthonormal_matrix_are_rejected():
    with pytest.raises(ValueError, match="norm 2"):
        R.check_rotation(np.array([[0, 0, 0, 2.0]]), "quat_xyzw", "x")
    bad = np.eye(3).ravel()[None] * 1.1
    with pytest.raises(ValueError, match="not orthonormal"):
        R.check_rotation(bad, "matrix", "x")
    reflection = np.diag([1.0, 1.0, -1.0]).ravel()[None]
    with pytest.raises(ValueError, match="det = -1"):
        R.check_rotation(reflection, "matrix", "x")
