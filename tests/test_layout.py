import pytest

from tempovla.retime import ActionLayout, Part


@pytest.mark.parametrize(
    ("name", "dim"),
    [("libero", 7), ("bimanual_eef", 14), ("joint_velocity", 8), ("eef_delta_no_gripper", 6), ("eef_delta_quat", 8)],
)
def test_preset_dims(name, dim):
    assert ActionLayout.preset(name).dim == dim


def test_bimanual_has_two_arms_with_a_gripper_each():
    layout = ActionLayout.preset("bimanual_eef")
    assert layout.arms == (0, 1)
    assert layout.gripper_columns == (6, 13)


def test_typo_suggests_closest_preset():
    with pytest.raises(ValueError, match="did you mean 'libero'"):
        ActionLayout.preset("libro")


def test_overlap_and_gap_are_rejected():
    with pytest.raises(ValueError, match="overlaps"):
        ActionLayout("bad", (Part("translation", 0, 3), Part("gripper", 2, 3)))
    with pytest.raises(ValueError, match="undescribed"):
        ActionLayout("bad", (Part("translation", 0, 3), Part("gripper", 4, 5)))


def test_rotation_width_must_match_representation():
    with pytest.raises(ValueError, match="needs 4 columns"):
        Part("rotation", 0, 3, rotation="quat_xyzw")
    with pytest.raises(ValueError, match="unknown rotation representation"):
        Part("rotation", 0, 3, rotation="quaternion")
