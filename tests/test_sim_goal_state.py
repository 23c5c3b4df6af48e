"""The goal state: fixed slots for the objects and joints a task's goal names (pure; the real scenes where marked)."""

from __future__ import annotations

import importlib.util
from types import SimpleNamespace

import numpy as np
import pytest

from tempovla.sim.goal_episodes import with_goal_slots
from tempovla.sim.goal_state import (
    GOAL_JOINT_SLOTS,
    GOAL_SLOTS,
    GOAL_STATE_KEYS,
    expand_state_keys,
    goal_entities,
    goal_slots,
    owner,
)

HAS_LIBERO = importlib.util.find_spec("libero") is not None
needs_libero = pytest.mark.skipif(not HAS_LIBERO, reason="needs the sim extra: pip install -e '.[sim]'")
CABINET = ["wooden_cabinet_1_top_level", "wooden_cabinet_1_middle_level", "wooden_cabinet_1_bottom_level"]


def test_owner_of_a_region_is_its_object_or_fixture() -> None:
    assert owner("basket_1_contain_region") == "basket_1"
    assert owner("wooden_cabinet_1_top_region") == "wooden_cabinet_1"
    assert owner("akita_black_bowl_1") == "akita_black_bowl_1"
    assert owner("main_table_stove_front_region") == "main_table_stove_front_region"  # no number: itself


def test_goal_entities_in_order_of_first_mention_with_region_owners() -> None:
    goal = [["on", "porcelain_mug_1", "plate_1"], ["on", "white_yellow_mug_1", "plate_2"]]
    objects = ["plate_2", "white_yellow_mug_1", "plate_1", "porcelain_mug_1", "red_coffee_mug_1"]
    assert goal_entities(goal, objects, []) == (("porcelain_mug_1", "plate_1", "white_yellow_mug_1", "plate_2"), ())
    basket = [["in", "cream_cheese_1", "basket_1_contain_region"], ["in", "butter_1", "basket_1_contain_region"]]
    assert goal_entities(basket, ["basket_1", "butter_1", "cream_cheese_1", "milk_1"], []) == (
        ("cream_cheese_1", "basket_1", "butter_1"),
        (),
    )


def test_goal_entities_take_the_named_fixtures_joints_sorted_by_name() -> None:
    goal = [["open", "wooden_cabinet_1_top_region"], ["in", "akita_black_bowl_1", "wooden_cabinet_1_top_region"]]
    objects, joints = goal_entities(goal, ["akita_black_bowl_1", "plate_1"], [*CABINET, "flat_stove_1_button"])
    assert objects == ("akita_black_bowl_1",)
    assert joints == tuple(sorted(CABINET))
    # the order the simulator lists joints in does not matter
    assert goal_entities(goal, ["akita_black_bowl_1"], list(reversed(CABINET)))[1] == joints
    # a table region has no owner: nothing
    assert goal_entities([["on", "plate_1", "main_table_stove_front_region"]], ["plate_1"], CABINET) == (
        ("plate_1",),
        (),
    )


def test_goal_entities_refuse_more_than_the_slots_naming_the_goal() -> None:
    names = [f"can_{i}" for i in range(GOAL_SLOTS + 1)]
    goal = [["on", n, "plate_1_region"] for n in names]
    with pytest.raises(ValueError, match=r"names 6 objects; the goal state has 4 slots"):
        goal_entities(goal, [*names, "plate_1"], [])
    joints = [f"cab_1_j{i}" for i in range(GOAL_JOINT_SLOTS + 1)]
    with pytest.raises(ValueError, match=r"\(open cab_1_top\) moves 4 joints"):
        goal_entities([["open", "cab_1_top"]], [], joints)


def _step(mug: tuple[float, float, float], door: float) -> dict[str, np.ndarray]:
    eef = np.array([0.1, 0.2, 0.9])
    return {
        "robot0_eef_pos": eef,
        "robot0_eef_quat": np.array([0.0, 0.0, 0.0, 1.0]),
        "robot0_gripper_qpos": np.array([0.04, -0.04]),
        "mug_1_pos": np.array(mug),
        "mug_1_quat": np.array([0.0, 0.0, 0.0, 1.0]),
        "mug_1_to_eef_pos": np.array(mug) - eef,
        "microwave_1_microjoint_qpos": np.array([door]),
    }


def test_goal_slots_fill_named_objects_and_zero_the_rest() -> None:
    out = goal_slots(_step((0.3, -0.1, 0.95), -1.2), ("mug_1",), ("microwave_1_microjoint",))
    assert set(out) == set(GOAL_STATE_KEYS) - {"robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"}
    np.testing.assert_array_equal(out["goal0_pos"], [0.3, -0.1, 0.95])
    np.testing.assert_allclose(out["goal0_to_eef_pos"], [0.2, -0.3, 0.05])
    np.testing.assert_array_equal(out["goal0_present"], [1.0])
    for i in range(1, GOAL_SLOTS):
        assert not out[f"goal{i}_pos"].any() and not out[f"goal{i}_present"].any()
    np.testing.assert_array_equal(out["goal_joints_qpos"], [-1.2, 0.0, 0.0])
    width = sum(np.asarray(v).size for k, v in {**_step((0, 0, 0), 0), **out}.items() if k in GOAL_STATE_KEYS)
    assert width == 9 + GOAL_SLOTS * 11 + GOAL_JOINT_SLOTS == 56


def test_goal_slots_of_a_demo_match_its_steps() -> None:
    steps = [_step((0.3 + 0.01 * t, -0.1, 0.95), -0.1 * t) for t in range(4)]
    demo = {k: np.stack([s[k] for s in steps]) for k in steps[0]}
    whole = goal_slots(demo, ("mug_1",), ("microwave_1_microjoint",))
    for t, s in enumerate(steps):
        one = goal_slots(s, ("mug_1",), ("microwave_1_microjoint",))
        for k in one:
            np.testing.assert_array_equal(whole[k][t], one[k])
    assert whole["goal1_quat"].shape == (4, 4) and whole["goal_joints_qpos"].shape == (4, GOAL_JOINT_SLOTS)


def test_expand_state_keys() -> None:
    assert expand_state_keys(("goal",)) == GOAL_STATE_KEYS
    assert expand_state_keys(("ee_pos", "gripper_states")) == ("ee_pos", "gripper_states")


def test_with_goal_slots_needs_a_libero_task() -> None:
    ep = SimpleNamespace(name="demo_0", obs=_step((0, 0, 0), 0), attrs={})
    with pytest.raises(ValueError, match=r"episode 'demo_0' names no LIBERO task"):
        with_goal_slots([ep])


@needs_libero
@pytest.mark.sim
def test_the_simulator_emits_the_goal_state_a_file_would_get() -> None:
    """libero_10 task 9 (the mug into the microwave, then shut it): the live goal keys are those
    :func:`with_goal_slots` derives from the same observation's stored object and joint keys."""
    from tempovla.data.episodes import Episode
    from tempovla.sim.env import init_states, make_env

    env = make_env("libero_10", 9, images=False)
    try:
        obs = env.reset(init_states("libero_10", 9)[0], settle_steps=2)
    finally:
        env.close()
    objects, joints = env.goal_entities
    assert objects == ("white_yellow_mug_1",) and len(joints) == 1 and joints[0].startswith("microwave_1")
    stored = {k: v[None] for k, v in obs.items() if not k.startswith("goal") and v.ndim == 1}
    ep = Episode("demo_0", np.zeros((1, 7)), obs=stored, attrs={"suite": "libero_10", "task_index": 9})
    (derived,) = with_goal_slots([ep])
    for key in GOAL_STATE_KEYS:
        np.testing.assert_allclose(derived.obs[key][0], obs[key], err_msg=key)
