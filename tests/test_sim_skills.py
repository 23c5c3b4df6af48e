"""Planning skills from BDDL goal predicates (pure, no simulator) and the up-front refusal; real scenes where marked."""

from __future__ import annotations

import importlib.util

import pytest

from tempovla.expert.generate import parse_suites, suite_summary
from tempovla.expert.planner import Step, Thing, UnsupportedGoal, check_heads, plan

HAS_LIBERO = importlib.util.find_spec("libero") is not None
needs_libero = pytest.mark.skipif(not HAS_LIBERO, reason="needs the sim extra: pip install -e '.[sim]'")


def _attempt(suite: str, task: int, seed: int, attempt: int, max_steps: int = 600) -> object:
    """The expert's episode of ``tempovla generate --suite SUITE --tasks TASK --seed SEED``'s attempt ``attempt``
    (the same fresh placement and pace), in an env of its own."""
    from tempovla.expert.generate import episode_rng, placement_seed
    from tempovla.expert.run import run_expert
    from tempovla.sim.env import make_env

    env = make_env(suite, task, images=False)
    try:
        start = env.sample_init_state(placement_seed(seed, task, attempt))
        return run_expert(env, start, episode_rng(seed, task, attempt), max_steps=max_steps)
    finally:
        env.close()


def _things(*items: Thing) -> dict[str, Thing]:
    return {t.name: t for t in items}


KITCHEN = _things(
    Thing("bowl_1", "object", height=0.05),
    Thing("plate_1", "object", height=0.019, width=0.137),
    Thing("pudding_1", "object", height=0.027, width=0.046),
    Thing("mug_1", "object", height=0.10),
    Thing("pot_1", "object", height=0.15),
    Thing("pot_2", "object", height=0.15),
    Thing("cabinet_1", "fixture"),
    Thing("cabinet_1_bottom_region", "drawer", parent="cabinet_1"),
    Thing("cabinet_1_top_side", "region", parent="cabinet_1"),
    Thing("stove_1", "knob"),
    Thing("stove_1_cook_region", "region", parent="stove_1"),
    Thing("microwave_1", "door"),
    Thing("microwave_1_heating_region", "region", parent="microwave_1"),
    Thing("table_front_region", "region"),
)


def test_open_a_drawer() -> None:
    assert plan([["open", "cabinet_1_bottom_region"]], KITCHEN) == [
        Step("open", ("cabinet_1_bottom_region",), ("open", "cabinet_1_bottom_region"))
    ]


def test_into_a_drawer_then_close_it_is_reordered_and_opens_first() -> None:
    # libero_10 lists the close before the put; the drawer is opened first when it is shut (skipped if open)
    goal = [["close", "cabinet_1_bottom_region"], ["in", "bowl_1", "cabinet_1_bottom_region"]]
    assert [(s.skill, s.args) for s in plan(goal, KITCHEN)] == [
        ("open", ("cabinet_1_bottom_region",)),
        ("pick_place", ("bowl_1", "cabinet_1_bottom_region")),
        ("close", ("cabinet_1_bottom_region",)),
    ]


def test_into_the_microwave_then_close_the_door() -> None:
    goal = [["in", "mug_1", "microwave_1_heating_region"], ["close", "microwave_1"]]
    assert [(s.skill, s.args, s.predicate) for s in plan(goal, KITCHEN)] == [
        ("open", ("microwave_1",), ("open", "microwave_1")),
        ("insert", ("mug_1", "microwave_1_heating_region"), ("in", "mug_1", "microwave_1_heating_region")),
        ("close", ("microwave_1",), ("close", "microwave_1")),
    ]


def test_stove_on_then_pot_on_it() -> None:
    goal = [["turnon", "stove_1"], ["on", "pot_1", "stove_1_cook_region"]]
    assert [(s.skill, s.args) for s in plan(goal, KITCHEN)] == [
        ("turnon", ("stove_1",)),
        ("pick_place", ("pot_1", "stove_1_cook_region")),
    ]


def test_objects_sharing_a_target_get_slots() -> None:
    goal = [["on", "pot_1", "stove_1_cook_region"], ["on", "pot_2", "stove_1_cook_region"], ["turnon", "stove_1"]]
    steps = plan(goal, KITCHEN)
    assert [(s.skill, s.slot, s.slots) for s in steps] == [("pick_place", 0, 2), ("pick_place", 1, 2), ("turnon", 0, 1)]


def test_flat_object_onto_a_table_region_is_pushed_but_not_onto_a_fixture() -> None:
    assert plan([["on", "plate_1", "table_front_region"]], KITCHEN)[0].skill == "push"
    assert plan([["on", "plate_1", "cabinet_1_top_side"]], KITCHEN)[0].skill == "pick_place"
    assert plan([["on", "bowl_1", "table_front_region"]], KITCHEN)[0].skill == "pick_place"
    # flat but narrow enough for the open fingers: picked, not pushed
    assert plan([["on", "pudding_1", "table_front_region"]], KITCHEN)[0].skill == "pick_place"


def test_unknown_predicate_is_refused_naming_it() -> None:
    with pytest.raises(UnsupportedGoal, match=r"no expert skill for the goal predicate \(stack bowl_1 plate_1\)"):
        plan([["on", "bowl_1", "plate_1"], ["stack", "bowl_1", "plate_1"]], KITCHEN)
    with pytest.raises(UnsupportedGoal, match=r"\(open\)"):
        check_heads([["open"]])  # wrong arity


def test_wrong_kind_is_refused_naming_predicate_and_kind() -> None:
    with pytest.raises(UnsupportedGoal, match=r"\(open bowl_1\): 'bowl_1' is a object, the skill needs a drawer"):
        plan([["open", "bowl_1"]], KITCHEN)
    with pytest.raises(UnsupportedGoal, match=r"\(turnon microwave_1\): 'microwave_1' is a door"):
        plan([["turnon", "microwave_1"]], KITCHEN)
    with pytest.raises(UnsupportedGoal, match=r"names 'fork_1', which is not in the scene"):
        plan([["in", "fork_1", "cabinet_1_bottom_region"]], KITCHEN)


def test_thing_kind_is_checked() -> None:
    with pytest.raises(ValueError, match=r"unknown kind 'lid' for 'x'"):
        Thing("x", "lid")


def test_a_rim_grip_turns_away_from_a_handle_on_its_side_and_only_then() -> None:
    import numpy as np

    from tempovla.expert.geometry import rim_side_clear_of_handle

    back = np.array([0.0, -1.0])
    # no handle (under 5 mm of offset), or one 90 degrees off: the side as asked
    assert np.allclose(rim_side_clear_of_handle(back, [0.0, -0.004]), back)
    assert np.allclose(rim_side_clear_of_handle(back, [-0.02, 0.0]), back)
    # the handle right on the side: turned 70 degrees (either way keeps 70 degrees from it)
    turned = rim_side_clear_of_handle(back, [0.0, -0.02])
    assert np.isclose(np.degrees(np.arccos(turned @ back)), 70.0)
    # a handle 30 degrees toward +x of the side: turned the other way, 100 degrees from the handle
    h = np.array([np.sin(np.radians(30.0)), -np.cos(np.radians(30.0))])
    turned = rim_side_clear_of_handle(back, 0.02 * h)
    assert np.isclose(np.degrees(np.arccos(turned @ h)), 100.0)
    assert turned[0] < 0


def test_a_flat_grasp_moves_its_hand_clear_of_a_tall_neighbour_and_only_where_a_shift_helps() -> None:
    import numpy as np

    from tempovla.expert.geometry import hand_clearance_shift

    # libero_10 task 1 as traced: the cream cheese lying flat, 8.1 cm long along x, gripped across its 4.2 cm,
    # at x 0.115, fingers along y; a standing milk carton at x 0.037-0.089, 12.5 cm tall, beside it
    pt, reach = np.array([0.115, -0.183, 0.449]), 0.041
    milk = (np.array([0.037, -0.125, 0.437]), np.array([0.089, -0.072, 0.568]))
    shift = hand_clearance_shift(pt, 0.0, [milk], reach)
    # the hand reaches 3.5 cm either side of the grasp across the fingers: 0.115 - 0.035 = 0.080 < 0.089, so move
    # +x by 0.089 - 0.080 + 0.005
    assert np.allclose(shift, [0.014, 0.0, 0.0])
    # a neighbour lower than the hand's underside (2.4 cm over the grasp), or beyond the hand's ends: no shift
    low = (milk[0], np.array([0.089, -0.072, 0.470]))
    far = (milk[0] + [0, 0.2, 0], milk[1] + [0, 0.2, 0])
    assert np.allclose(hand_clearance_shift(pt, 0.0, [low, far], reach), 0.0)
    # one reaching across the grasp line (a basket), or neighbours on both sides: no shift
    basket = (np.array([0.05, -0.15, 0.437]), np.array([0.20, -0.10, 0.60]))
    mirror = (np.array([0.141, -0.125, 0.437]), np.array([0.193, -0.072, 0.568]))
    assert np.allclose(hand_clearance_shift(pt, 0.0, [basket], reach), 0.0)
    assert np.allclose(hand_clearance_shift(pt, 0.0, [milk, mirror], reach), 0.0)
    # capped so the fingers stay 1.5 cm inside the object's end
    assert np.allclose(hand_clearance_shift(pt, 0.0, [milk], 0.025), [0.010, 0.0, 0.0])


def test_a_moka_pots_lid_knob_is_found_and_flat_tops_and_wide_shoulders_have_none() -> None:
    import numpy as np

    from tempovla.expert.geometry import top_knob

    def box(lo: list[float], hi: list[float]) -> tuple[np.ndarray, np.ndarray]:
        return np.array(lo), np.array(hi)

    # libero_10 task 2's moka pot as measured (seed 13, attempt 0): the hexagonal body's plates up to 1.033, the spout
    # and handle up to 1.034, the lid knob 1.029-1.052, 1.0 x 1.2 cm
    body = [box([0.02, -0.047, 0.9], [0.07, 0.003, 1.033]), box([0.004, -0.025, 0.9], [0.027, 0.009, 1.033])]
    spout = box([0.028, 0.008, 0.984], [0.063, 0.02, 1.033])
    handle = box([0.039, -0.113, 1.006], [0.052, -0.082, 1.034])
    knob = box([0.04, -0.027, 1.029], [0.05, -0.015, 1.052])
    found = top_knob([*body, spout, handle, knob])
    assert found is not None
    assert np.allclose(found[0], [0.045, -0.021]) and np.isclose(found[1], 1.034)
    # without the knob the top is flat within the rise (handle 1 mm over the body): none
    assert top_knob([*body, spout, handle]) is None
    # a knob wider than a neck (a 4-cm cap): none; a single box: none
    assert top_knob([*body, box([0.02, -0.03, 1.03], [0.06, 0.01, 1.06])]) is None
    assert top_knob([knob]) is None
    # the rise is a parameter: a 1.8-cm knob is none at a 2-cm rise
    assert top_knob([*body, knob], rise=0.02) is None


def test_the_way_down_to_a_grasp_comes_in_above_a_carton_it_would_sweep_through_and_only_then() -> None:
    import numpy as np

    from tempovla.expert.geometry import CLEARANCE, HAND, approach_height

    # libero_10 task 1 as traced (seed 1, attempt 1): the hand starts at its home pose and goes down diagonally to
    # hover over the cream cheese; the milk carton (12.5 cm tall) stands half way, and the fingers (1.3 cm below the
    # hand) pass it at 0.55-0.59 m, under its top (0.568): it fell onto the cream cheese
    start, hover = np.array([-0.058, 0.0, 0.681]), np.array([0.114, -0.187, 0.502])
    milk = (np.array([0.004, -0.151, 0.437]), np.array([0.057, -0.098, 0.568]))
    assert np.isclose(approach_height(start, hover, [milk]), 0.568 + HAND.fingertip_drop + CLEARANCE.approach_margin)
    # the butter lying flat on the way (1.7 cm tall), or a carton 6 cm beside the path: the straight move
    butter = (np.array([0.022, -0.12, 0.437]), np.array([0.098, -0.08, 0.454]))
    aside = (milk[0] + [0.0, 0.16, 0.0], milk[1] + [0.0, 0.16, 0.0])
    assert approach_height(start, hover, [butter, aside]) is None
    # a hover point already above the carton's top plus the margin: nothing to add
    assert approach_height(start, hover + np.array([0.0, 0.0, 0.1]), [milk]) is None
    # starting low, right beside the carton: in the way from the first step
    assert approach_height(np.array([0.03, -0.09, 0.5]), hover, [milk]) is not None
    # an open drawer over the hover point, its underside 10 cm up: no room to come in high, the straight move
    drawer = (np.array([0.05, -0.25, 0.60]), np.array([0.25, -0.05, 0.68]))
    assert approach_height(start, hover, [milk], [drawer]) is None
    # the same drawer 30 cm higher leaves the room
    high = (drawer[0] + [0.0, 0.0, 0.3], drawer[1] + [0.0, 0.0, 0.3])
    assert approach_height(start, hover, [milk], [high]) is not None


def test_a_bowl_under_an_open_drawer_is_slid_out_before_the_lift_and_only_then() -> None:
    import numpy as np

    from tempovla.expert.geometry import CLEARANCE, HAND, overhang_slide

    # libero_goal task 3 as traced (seed 5, attempt 0): the bowl gripped by its robot-side rim, fingers along x
    # (yaw pi/2), the open top drawer's box 10 cm over the table reaching back to x -0.083 and out to y 0.023
    pt, yaw = np.array([-0.133, -0.011, 0.926]), np.pi / 2
    drawer = (np.array([-0.083, -0.18, 1.054]), np.array([0.136, 0.023, 1.122]))
    bowl = (np.array([-0.151, -0.064, 0.9]), np.array([-0.044, 0.043, 0.951]))
    wine = (np.array([-0.212, -0.072, 0.9]), np.array([-0.169, -0.027, 1.057]))  # standing right behind the bowl
    # alone: back toward the robot (-x) until the hand's far end (10.5 cm along the fingers) is 1 cm past x -0.083
    alone = overhang_slide(pt, yaw, [drawer], bowl, [], 0.35)
    assert np.allclose(alone, [-0.083 - HAND.half_length - 0.01 - pt[0], 0.0, 0.0], atol=1e-9)
    # the wine bottle blocks that way: sideways (+y) until the hand's side (3.5 cm) is 1 cm past y 0.023
    side = overhang_slide(pt, yaw, [drawer], bowl, [wine], 0.35)
    assert np.allclose(side, [0.0, 0.023 + HAND.half_width + 0.01 - pt[1], 0.0], atol=1e-9)
    # the cream cheese lying flat in that way (1.8 cm over the bowl's bottom) is nudged aside, not a wall (seed 61
    # attempt 2: with it counted, every way was blocked, the lift met the drawer and the bowl slipped out)
    cheese = (np.array([-0.088, 0.097, 0.9]), np.array([-0.007, 0.14, 0.918]))
    assert np.allclose(overhang_slide(pt, yaw, [drawer], bowl, [wine, cheese], 0.35), side, atol=1e-9)
    # a box just over CLEARANCE.slide_past above the bowl's bottom is a wall: with the bottle behind, no way is left
    box = (cheese[0], cheese[1] + [0.0, 0.0, 0.9 + CLEARANCE.slide_past + 0.001 - 0.918])
    assert overhang_slide(pt, yaw, [drawer], bowl, [wine, box], 0.35) is None
    # a drawer beyond the lift, or shut away from the hand's footprint: no slide
    high = (drawer[0] + [0, 0, 0.4], drawer[1] + [0, 0, 0.4])
    shut = (drawer[0] + [0.22, 0, 0], drawer[1] + [0.22, 0, 0])
    assert np.allclose(overhang_slide(pt, yaw, [high, shut], bowl, [wine], 0.35), 0.0)
    # hemmed in on all four sides: None (the caller lifts straight, as before)
    up = np.array([0.0, 0.0, 0.2])
    walls = [(bowl[0] + d, bowl[1] + d + up) for d in 0.11 * np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]])]
    assert overhang_slide(pt, yaw, [drawer], bowl, walls, 0.35) is None


def test_what_stands_over_an_upright_hand_is_told_by_its_footprint_and_the_lift() -> None:
    import numpy as np

    from tempovla.expert.geometry import HAND, overhanging

    # libero_goal task 3 as traced (seed 61 attempt 24): the rim gripped at x -0.115, fingers along x
    pt, yaw = np.array([-0.115, 0.0, 0.926]), np.pi / 2
    drawer = (np.array([-0.083, -0.213, 1.054]), np.array([0.136, -0.009, 1.122]))
    (corners,) = overhanging(pt, yaw, [drawer], HAND.height)
    assert np.allclose(corners.min(axis=0), [-0.083 + 0.115, -0.213])
    # the hand's far end (10.5 cm along the fingers) short of the drawer's front: nothing over it
    clear = np.array([-0.083 - HAND.half_length - 0.001, 0.0, 0.926])
    assert overhanging(clear, yaw, [drawer], HAND.height) == []
    # the same drawer more than the lift over the hand's underside, or under it: nothing over it
    assert overhanging(pt, yaw, [drawer], 1.054 - 0.926 - HAND.underside - 0.001) == []
    low = (drawer[0] - [0, 0, 0.2], drawer[1] - [0, 0, 0.2])
    assert overhanging(pt, yaw, [low], HAND.height) == []


def _box(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> tuple[object, object]:
    import numpy as np

    return np.array(lo), np.array(hi)


# libero_10 task 9's microwave as its collision boxes read (seed 31 attempt 0): the side walls past the front face
# (y 0.262), the top slab and the floor, the control panel's front, the door standing open beside the doorway
MICROWAVE = [
    _box((-0.173, 0.262, 0.92), (-0.144, 0.461, 1.107)),  # left wall
    _box((0.064, 0.262, 0.92), (0.172, 0.461, 1.107)),  # right wall
    _box((-0.144, 0.262, 1.088), (0.064, 0.431, 1.107)),  # top slab
    _box((-0.144, 0.262, 0.92), (0.064, 0.43, 0.944)),  # floor
    _box((0.088, 0.239, 0.92), (0.173, 0.263, 1.107)),  # control panel
    _box((-0.197, 0.004, 0.924), (-0.119, 0.262, 1.108)),  # the open door
]


def test_the_way_through_a_doorway_is_aimed_at_the_middle_of_what_is_free_along_it() -> None:
    """The heating region's centre (x 0) is 4 cm right of the microwave's inside (x -0.144 to 0.064): a cup aimed
    at it met the right wall's edge. Across the inside alone the middle is 4 cm left (the offset is along
    ``(-inward_y, inward_x)``, world -x here); over the whole way in from the mouth the open door's edge (x -0.119)
    binds instead; the floor and the slab (outside the heights) and boxes off the way do not count."""
    import numpy as np

    from tempovla.expert.geometry import doorway_middle

    p, inward = np.array([0.0, 0.36, 1.016]), np.array([0.0, 1.0, 0.0])
    inside, way = (-0.0635, -0.0635), (-0.18, -0.0635)  # depths along inward from p (negative: toward the mouth)
    assert doorway_middle(MICROWAVE, p, inward, inside, 0.96, 1.07) == pytest.approx(0.04)
    assert doorway_middle(MICROWAVE, p, inward, way, 0.96, 1.07) == pytest.approx((0.119 - 0.064) / 2.0)
    # the door swung wider than the wall: the wall binds again
    wide = [*MICROWAVE[:5], _box((-0.225, 0.005, 0.924), (-0.173, 0.265, 1.108))]
    assert doorway_middle(wide, p, inward, way, 0.96, 1.07) == pytest.approx(0.04)
    # nothing on one side (the right wall and panel gone): no shift
    assert doorway_middle([MICROWAVE[0], MICROWAVE[5]], p, inward, way, 0.96, 1.07) == 0.0
    # the same fixture turned a quarter about z (inward along +x): the same offset
    turn = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # (x, y) -> (y, -x)

    def turned(box: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        a, b = turn @ box[0], turn @ box[1]
        return np.minimum(a, b), np.maximum(a, b)

    got = doorway_middle([turned(b) for b in MICROWAVE], turn @ p, turn @ inward, way, 0.96, 1.07)
    assert got == pytest.approx((0.119 - 0.064) / 2.0)


def test_parse_suites() -> None:
    assert parse_suites("all") == ("libero_spatial", "libero_object", "libero_goal", "libero_10")
    assert parse_suites("libero_goal, libero_10") == ("libero_goal", "libero_10")
    with pytest.raises(ValueError, match=r"unknown suite 'libero_gaol'.*did you mean 'libero_goal'"):
        parse_suites("libero_goal,libero_gaol")
    with pytest.raises(ValueError, match="names a suite twice"):
        parse_suites("libero_10,libero_10")


def test_suite_summary_counts_core_seconds_per_kept_demo() -> None:
    rows = [
        {"task": 0, "kept": 2, "attempts": 2, "seconds": 30.0},
        {"task": 1, "kept": 1, "attempts": 3, "seconds": 45.0, "thrown": 1},
    ]
    s = suite_summary("libero_goal", rows, 2)
    assert s["thrown"] == 1  # a summary written before the count (task 0) counts none
    got = (s["kept"], s["asked"], s["attempts"], s["core_seconds"], s["core_seconds_per_kept"])
    assert got == (3, 4, 5, 75.0, 25.0)
    assert s["success_rate"] == pytest.approx(0.6) and s["tasks_short"] == [1]
    assert (
        suite_summary("libero_10", [{"task": 0, "kept": 0, "attempts": 4, "seconds": 9.0}], 1)["core_seconds_per_kept"]
        is None
    )


def test_cli_refuses_tasks_with_several_suites(capsys: pytest.CaptureFixture[str]) -> None:
    from tempovla.expert.cli import main

    argv = ["generate", "--suite", "libero_goal,libero_10", "--tasks", "0", "--episodes-per-task", "1", "--out", "x"]
    rc = main(argv)
    assert rc == 2 and "--tasks applies to one suite" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------- real LIBERO
@needs_libero
@pytest.mark.sim
@pytest.mark.parametrize("suite", ["libero_goal", "libero_10"])
def test_every_goal_of_the_suite_has_skills(suite: str) -> None:
    from tempovla.sim.env import n_tasks, task_info
    from tempovla.sim.goal_state import bddl_goal

    for t in range(n_tasks(suite)):
        check_heads(bddl_goal(task_info(suite, t).bddl_file))


@needs_libero
@pytest.mark.sim
def test_a_mugs_cup_centre_is_the_centre_of_its_wall_not_of_its_box() -> None:
    import numpy as np

    from tempovla.expert.generate import placement_seed
    from tempovla.expert.scene import Scene
    from tempovla.sim.env import make_env

    env = make_env("libero_10", 9)  # the yellow-and-white mug goes into the microwave
    env.reset(env.sample_init_state(placement_seed(0, 9, 1)))
    scene = Scene(env)
    mug = "white_yellow_mug_1"
    bodies = scene._descendants(scene.body_id(mug))
    geoms = [g for g in range(scene.m.ngeom) if int(scene.m.geom_bodyid[g]) in bodies and scene.m.geom_contype[g]]
    # the wall: the geoms of the most common shape (a ring of upright slabs)
    sizes = [tuple(np.round(scene.m.geom_size[g], 4)) for g in geoms]
    ring = [g for g, s in zip(geoms, sizes, strict=True) if s == max(set(sizes), key=sizes.count)]
    assert len(ring) >= 12
    wall = np.array([scene.d.geom_xpos[g][:2] for g in ring])
    lo, hi = scene.box(mug)
    for centre, spread in ((scene.cup_centre(mug), 0.003), ((lo[:2] + hi[:2]) / 2.0, None)):
        radii = np.linalg.norm(wall - centre, axis=1)
        if spread is not None:
            assert radii.std() < spread  # every wall slab as far from the cup's centre
        else:
            assert radii.std() > 0.005  # the box centre is pulled toward the handle
    env.close()


@needs_libero
@pytest.mark.sim
def test_scene_things_read_from_the_real_scene() -> None:
    from tempovla.expert.planner import plan_for_env, scene_things
    from tempovla.sim.env import make_env

    with make_env("libero_goal", 0) as env:
        things = scene_things(env)
        assert things["wooden_cabinet_1_middle_region"].kind == "drawer"
        assert things["wooden_cabinet_1_middle_region"].parent == "wooden_cabinet_1"
        assert things["flat_stove_1"].kind == "knob"
        assert things["wooden_cabinet_1"].kind == "fixture"
        assert things["plate_1"].kind == "object" and things["plate_1"].height < 0.03
        assert things["plate_1"].width > 0.12  # too wide for the open fingers: pushed
        assert things["main_table_stove_front_region"] == Thing("main_table_stove_front_region", "region")
        assert [s.skill for s in plan_for_env(env)] == ["open"]
    with make_env("libero_10", 6) as env:  # the mug on the plate, the flat pudding box right of the plate
        things = scene_things(env)
        assert things["chocolate_pudding_1"].height < 0.03 and things["chocolate_pudding_1"].width < 0.06
        assert [s.skill for s in plan_for_env(env)] == ["pick_place", "pick_place"]
    with make_env("libero_10", 9) as env:  # the yellow-and-white mug into the microwave, then close it
        things = scene_things(env)
        assert things["microwave_1"].kind == "door"
        assert [s.skill for s in plan_for_env(env)] == ["open", "insert", "close"]


@needs_libero
@pytest.mark.sim
def test_generate_refuses_an_unsupported_goal_before_any_attempt(
    tmp_path: object, monkeypatch: pytest.MonkeyPatch
) -> None:
    from pathlib import Path

    from tempovla.expert.generate import GenerateConfig, generate
    from tempovla.sim import goal_state

    monkeypatch.setattr(goal_state, "bddl_goal", lambda path: [["open", "x"], ["up", "bowl_1"]])
    out = Path(str(tmp_path)) / "d"
    with pytest.raises(UnsupportedGoal, match=r"libero_goal task 0 \(open_the_middle_drawer.*\(up bowl_1\)"):
        generate(GenerateConfig("libero_goal", 1, str(out), tasks=(0,)), show_progress=False)
    assert not any(out.rglob("*.npz")) and not any(out.rglob("*.hdf5"))


@needs_libero
@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.parametrize(("suite", "task"), [("libero_goal", 0), ("libero_10", 3)])
def test_a_drawer_task_keeps_a_demo(suite: str, task: int, tmp_path: object) -> None:
    """libero_goal 0 opens the middle drawer; libero_10 3 puts the bowl into the open bottom drawer and shuts it."""
    import h5py

    from tempovla.expert.generate import GenerateConfig, generate

    (summary,) = generate(
        GenerateConfig(suite, 1, str(tmp_path), tasks=(task,), seed=0, max_attempts=3), show_progress=False
    )
    assert summary["kept"] == 1
    (path,) = list(__import__("pathlib").Path(str(tmp_path)).glob("*.hdf5"))
    with h5py.File(path, "r") as f:
        assert f["data"].attrs["num_demos"] == 1 and f["data/demo_0/actions"].shape[1] == 7


@needs_libero
@pytest.mark.sim
@pytest.mark.slow
def test_a_plate_beside_the_cabinet_is_slid_by_fingertips_pressed_on_its_floor(monkeypatch: pytest.MonkeyPatch) -> None:
    """libero_goal 5 (push the plate to the front of the stove), seed 31 attempt 0: the plate lies against the
    cabinet, so a hand pushing from behind stopped 1.6 cm short of its start, came down on the rim, tipped the plate
    up and ran out of its 600 steps. Slid by the fingertips pressed on its floor it arrives, and it stays flat."""
    from tempovla.expert import skills

    heights: list[float] = []
    slide = skills.SkillExpert._slide

    def watched(self: skills.SkillExpert, obj: str, goal: object) -> None:
        lo, hi = self.scene.box(obj)
        heights.append(float(hi[2] - lo[2]))  # the plate's box as the slide begins: 1.9 cm flat, 5-6 cm tipped up
        slide(self, obj, goal)

    monkeypatch.setattr(skills.SkillExpert, "_slide", watched)
    result = _attempt("libero_goal", 5, 31, 0)
    assert result.success and len(result.actions) < 400
    assert heights and max(heights) < 0.03


@needs_libero
@pytest.mark.sim
@pytest.mark.slow
def test_a_bowl_that_slips_out_on_the_lift_is_not_carried_with_an_empty_hand(monkeypatch: pytest.MonkeyPatch) -> None:
    """libero_goal 3 (the bowl into the top drawer), seed 31 attempt 11: the bowl, held by its rim, slips out of the
    fingers on the lift to the carry height (the fingers then read 1.6 mm apart, closed on nothing). The place went
    on with the empty hand before, aiming from the bowl on the table (its lowering went up, to z 1.67); now no place
    starts without the bowl in the fingers, and the bowl is picked again. Traced while a slide out from under the
    open drawer counted the flat cream cheese box as a wall (``CLEARANCE.slide_past`` 1 cm): set back to that, the
    way out is blocked again and the bowl slips as traced; at 3 cm it is slid out and does not slip (the next test)."""
    import dataclasses

    from tempovla.expert import geometry, skills
    from tempovla.expert.geometry import GRIP, UPRIGHT, Grasp
    from tempovla.expert.primitives import ALONE, PickResult

    monkeypatch.setattr(geometry, "CLEARANCE", dataclasses.replace(geometry.CLEARANCE, slide_past=0.01))

    widths: list[float] = []
    picks: list[bool] = []
    place, pick = skills.SkillExpert.place, skills.SkillExpert.pick

    def watched_place(self: skills.SkillExpert, obj: str, target: str, slot: tuple[int, int] = ALONE) -> None:
        widths.append(self.scene.gripper_width())
        place(self, obj, target, slot)

    def counted_pick(self: skills.SkillExpert, obj: str, grasp: Grasp = UPRIGHT) -> PickResult:
        result = pick(self, obj, grasp)
        picks.append(bool(result))
        return result

    monkeypatch.setattr(skills.SkillExpert, "place", watched_place)
    monkeypatch.setattr(skills.SkillExpert, "pick", counted_pick)
    _attempt("libero_goal", 3, 31, 11)
    assert picks[:1] == [True] and len(picks) >= 2  # lifted once, slipped, picked again
    assert all(w > GRIP.empty for w in widths)


@needs_libero
@pytest.mark.sim
@pytest.mark.slow
def test_a_bowl_hemmed_in_by_a_bottle_is_slid_out_past_the_flat_cream_cheese(monkeypatch: pytest.MonkeyPatch) -> None:
    """libero_goal 3, seed 61 attempt 2: the wine bottle behind the bowl and the cream cheese lying flat beside it
    blocked every way out from under the open drawer, the lift met the drawer, the bowl slipped out and the retry
    ran out of the 600 steps (627 with a longer cap). The flat box no longer blocks the slide: the first pick slides
    the bowl sideways past it, the first carry holds it, the demo ends well inside the cap."""
    from tempovla.expert import skills
    from tempovla.expert.primitives import ALONE

    slides: list[object] = []
    places: list[str] = []
    lift_clearance, place = skills.SkillExpert.lift_clearance, skills.SkillExpert.place

    def counted(self: skills.SkillExpert, obj: str, pt: object) -> object:
        slides.append(lift_clearance(self, obj, pt))  # type: ignore[arg-type]
        return slides[-1]

    def counted_place(self: skills.SkillExpert, obj: str, target: str, slot: tuple[int, int] = ALONE) -> None:
        places.append(target)
        place(self, obj, target, slot)

    monkeypatch.setattr(skills.SkillExpert, "lift_clearance", counted)
    monkeypatch.setattr(skills.SkillExpert, "place", counted_place)
    result = _attempt("libero_goal", 3, 61, 2)
    assert result.success and len(result.actions) < 520
    assert len(slides) == 1 and slides[0][1] > 0.03 and len(places) == 1  # type: ignore[index]


@needs_libero
@pytest.mark.sim
@pytest.mark.slow
def test_a_pick_stopped_on_the_open_drawer_gives_up_at_once_and_leans(monkeypatch: pytest.MonkeyPatch) -> None:
    """libero_goal 3, seed 61 attempt 24: the upright hand stops on the open drawer's front 6-7 cm over its hover
    point. It went on down, closed on nothing and lifted (232 steps) before the leaned retry, whose wrist then
    straightened on the lift under the drawer and stalled, and the episode ran out of the 600 steps. Now the first
    pick gives up there, and the leaned retry stays leaned up to the carry height."""
    from tempovla.expert import skills
    from tempovla.expert.geometry import UPRIGHT, Grasp
    from tempovla.expert.primitives import PickResult
    from tempovla.expert.skills.pick_place import PICK_PLACE

    picks: list[tuple[bool, int, PickResult]] = []  # (leaned, steps, lifted)
    lifts: list[bool] = []  # leaned on the lift to the carry height
    pick, move = skills.SkillExpert.pick, skills.SkillExpert.move

    def counted_pick(self: skills.SkillExpert, obj: str, grasp: Grasp = UPRIGHT) -> PickResult:
        leaned, n0 = grasp.tilt is not None, len(self.rec.actions)
        lifted = pick(self, obj, grasp)
        picks.append((leaned, len(self.rec.actions) - n0, lifted))
        return lifted

    def watched_move(self: skills.SkillExpert, target: object, **kwargs: object) -> None:
        if kwargs.get("max_steps") == PICK_PLACE.carry_lift_steps:  # pick_place's lift to the carry height
            lifts.append(kwargs.get("grasp", UPRIGHT).tilt is not None)  # type: ignore[union-attr]
        move(self, target, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(skills.SkillExpert, "pick", counted_pick)
    monkeypatch.setattr(skills.SkillExpert, "move", watched_move)
    result = _attempt("libero_goal", 3, 61, 24)
    (upright, n_upright, lifted_upright), (leaned, _, lifted) = picks
    assert not upright and not lifted_upright and n_upright < 150  # 232 when it went on down
    assert leaned and lifted and lifts == [True]
    assert result.success and len(result.actions) < 560


@needs_libero
@pytest.mark.sim
@pytest.mark.slow
def test_the_bowl_into_the_top_drawer_slides_out_from_under_it_and_goes_in(monkeypatch: pytest.MonkeyPatch) -> None:
    """libero_goal 3 (open the top drawer, put the bowl inside), seed 5 attempt 0: the open drawer stands over the
    bowl, so the bowl is slid out from under it before the lift (the lift stopped at the drawer's underside before,
    and the episode ran out of its 600 steps)."""
    from tempovla.expert import skills

    slides: list[bool] = []
    lift_clearance = skills.SkillExpert.lift_clearance

    def counted(self: skills.SkillExpert, obj: str, pt: object) -> object:
        slide = lift_clearance(self, obj, pt)  # type: ignore[arg-type]
        slides.append(bool(slide.any()))
        return slide

    monkeypatch.setattr(skills.SkillExpert, "lift_clearance", counted)
    result = _attempt("libero_goal", 3, 5, 0)
    assert result.success and len(result.actions) < 600
    assert slides and slides[0]  # the first pick slid the bowl


@needs_libero
@pytest.mark.sim
def test_generate_suites_writes_one_summary_per_suite(
    tmp_path: object, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import json
    from pathlib import Path

    from tempovla.expert import generate as gen

    calls = []

    def fake(cfg: gen.GenerateConfig, *, show_progress: bool = True) -> list[dict[str, object]]:
        calls.append((cfg.suite, cfg.out))
        return [
            {"task": 0, "kept": 2, "attempts": 4, "seconds": 10.0},
            {"task": 1, "kept": 2, "attempts": 2, "seconds": 6.0},
        ]

    monkeypatch.setattr(gen, "generate", fake)
    out = Path(str(tmp_path))
    cfg = gen.GenerateConfig("libero_goal", 2, str(out))
    gen.generate_suites(("libero_goal", "libero_10"), cfg, show_progress=False)
    assert calls == [("libero_goal", str(out / "libero_goal")), ("libero_10", str(out / "libero_10"))]
    rows = json.loads((out / "summary.json").read_text())["suites"]
    assert [(r["suite"], r["kept"], r["attempts"], r["core_seconds_per_kept"]) for r in rows] == [
        ("libero_goal", 4, 6, 4.0),
        ("libero_10", 4, 6, 4.0),
    ]
    lines = capsys.readouterr().out.splitlines()
    assert lines[-2].split() == ["libero_goal", "4/4", "6", "66.7%", "16", "4.0"]


@needs_libero
@pytest.mark.sim
@pytest.mark.slow
def test_the_cream_cheese_beside_the_milk_is_approached_from_above(monkeypatch: pytest.MonkeyPatch) -> None:
    """libero_10 1 (the cream cheese and the butter into the basket), seed 1 attempt 1: the straight way down to the
    cream cheese swept the fingers through the milk carton, which fell onto it, and the episode ran out of steps; now
    the hand comes in above the carton and both go in."""
    from tempovla.expert import skills

    vias: dict[str, float | None] = {}
    approach_height = skills.SkillExpert.approach_height

    def recorded(self: skills.SkillExpert, obj: str, hover: object) -> float | None:
        vias.setdefault(obj, approach_height(self, obj, hover))  # type: ignore[arg-type]
        return vias[obj]

    monkeypatch.setattr(skills.SkillExpert, "approach_height", recorded)
    result = _attempt("libero_10", 1, 1, 1, max_steps=1200)
    assert result.success and len(result.actions) < 700
    assert vias["cream_cheese_1"] is not None and vias["cream_cheese_1"] > 0.568  # above the carton's top


@needs_libero
@pytest.mark.sim
@pytest.mark.slow
def test_the_wine_bottle_goes_onto_the_rack_gripped_below_the_palm_and_set_down_low() -> None:
    """libero_goal 9 (the wine bottle on the rack), seed 11 attempt 0: gripped 4.5 cm under its top, the neck met
    the palm, tipped and pushed the hand aside, and every grasp closed on nothing; now it is gripped with its top
    clear of the palm, set down until it nearly touches the rack, and stays there."""
    from tempovla.expert.generate import episode_rng, placement_seed
    from tempovla.expert.geometry import HAND
    from tempovla.expert.run import run_expert
    from tempovla.expert.skills import SkillExpert
    from tempovla.sim.env import make_env

    env = make_env("libero_goal", 9, images=False)
    try:
        start = env.sample_init_state(placement_seed(11, 9, 0))
        env.reset(start, settle_steps=10)
        expert = SkillExpert(env, episode_rng(11, 9, 0))
        pt, top = expert.grasp_plan("wine_bottle_1")[0], expert.scene.box("wine_bottle_1")[1][2]
        result = run_expert(env, start, episode_rng(11, 9, 0), max_steps=600)
    finally:
        env.close()
    assert top - pt[2] > HAND.palm
    assert result.success and len(result.actions) < 400


@needs_libero
@pytest.mark.sim
@pytest.mark.slow
def test_the_moka_pot_after_the_stove_knob_is_gripped_by_its_lid_knob_with_the_hand_lined_up(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """libero_10 2 (turn on the stove, the moka pot onto it), seed 13 attempt 0: after the knob's turn the pick went
    down 89 degrees short of its yaw, one finger landed on the pot's hexagon (8.2 cm across its corners, wider than
    the open fingers) and all four grasps closed on nothing; now the hand lines up at the hover point and grips the
    lid knob."""
    import numpy as np

    from tempovla.expert import geometry, primitives
    from tempovla.expert import run as expert_run
    from tempovla.expert.generate import episode_rng, placement_seed
    from tempovla.sim.env import make_env

    errors: list[float] = []
    line_up = primitives.Expert.line_up

    def recorded(self: primitives.Expert, target: object, **kw: object) -> None:
        line_up(self, target, **kw)  # type: ignore[arg-type]
        _, r = self.env.eef_pose()
        errors.append(float(np.linalg.norm(geometry.rotvec_of(geometry.rot_z(self.yaw) @ geometry.R_DOWN @ r.T))))

    monkeypatch.setattr(primitives.Expert, "line_up", recorded)
    env = make_env("libero_10", 2, images=False)
    try:
        start = env.sample_init_state(placement_seed(13, 2, 0))
        env.reset(start, settle_steps=10)
        expert = primitives.Expert(env, episode_rng(13, 2, 0))
        pt = expert.grasp_plan("moka_pot_1")[0]
        knob = expert.scene.knob("moka_pot_1")
        result = expert_run.run_expert(env, start, episode_rng(13, 2, 0), max_steps=1200)
    finally:
        env.close()
    assert knob is not None and np.allclose(pt[:2], knob[0]) and pt[2] > knob[1]
    assert result.success and len(result.actions) < 600
    assert len(errors) == 1 and errors[0] < 0.25  # one pick, begun lined up to within 14 degrees


@needs_libero
@pytest.mark.sim
def test_aligning_a_hand_asked_to_lean_turns_it_to_the_lean() -> None:
    """``_align`` under a tilt (the microwave insert leans the fingers into the doorway) turns the hand to the tilted
    orientation its commands aim at; it used to check the untilted one, count a top-down hand as aligned, and return
    without a step."""
    import numpy as np

    from tempovla.expert.generate import episode_rng, placement_seed
    from tempovla.expert.geometry import Grasp, rotvec_of
    from tempovla.expert.skills import SkillExpert
    from tempovla.sim.env import make_env

    env = make_env("libero_10", 9, images=False)
    try:
        env.reset(env.sample_init_state(placement_seed(31, 9, 0)), settle_steps=10)
        expert = SkillExpert(env, episode_rng(31, 9, 0))
        lean = Grasp(tilt=expert._tilt_toward(expert.scene.site_pos("microwave_1_heating_region"), 0.6))
        want = lean.orientation(expert._down())
        _, r0 = env.eef_pose()
        assert np.linalg.norm(rotvec_of(want @ r0.T)) > 0.5  # the lean is a real turn from where the hand starts
        expert._align(max_steps=80, tol=0.1, grasp=lean)
        _, r = env.eef_pose()
    finally:
        env.close()
    assert len(expert.rec.actions) > 0
    assert np.linalg.norm(rotvec_of(want @ r.T)) < 0.1


@needs_libero
@pytest.mark.sim
def test_lining_up_a_hand_asked_to_lean_ends_once_it_leans() -> None:
    """``line_up`` (the pick's turn at the hover point) under a lean (a pick retried beyond an upright hand's reach)
    turns the hand to the leaned orientation its commands aim at and ends there. It used to compare the hand with
    the untilted one: a top-down hand ended at once without leaning, and a leaned one (as the pick's moves before it
    leave the hand) was held for all of ``max_steps``."""
    import numpy as np

    from tempovla.expert.generate import episode_rng, placement_seed
    from tempovla.expert.geometry import Grasp, rotvec_of
    from tempovla.expert.skills import SkillExpert
    from tempovla.sim.env import make_env

    env = make_env("libero_goal", 3, images=False)
    try:
        env.reset(env.sample_init_state(placement_seed(31, 3, 0)), settle_steps=10)
        expert = SkillExpert(env, episode_rng(31, 3, 0))
        pos, _ = env.eef_pose()
        lean = Grasp(tilt=expert._tilt_toward(pos + np.array([0.3, 0.0, 0.0]), 0.5))
        want = lean.orientation(expert._down())
        expert.line_up(lambda: pos, max_steps=100, grasp=lean)  # from top-down: turns to the lean
        _, r = env.eef_pose()
        first = len(expert.rec.actions)
        expert.line_up(lambda: pos, max_steps=100, grasp=lean)  # already leaned: ends at once
        again = len(expert.rec.actions) - first
    finally:
        env.close()
    assert 0 < first < 100
    assert np.linalg.norm(rotvec_of(want @ r.T)) < 0.2
    assert again < 5


@needs_libero
@pytest.mark.sim
@pytest.mark.slow
def test_a_mug_gripped_leaning_is_let_go_upright_in_the_microwave(monkeypatch: pytest.MonkeyPatch) -> None:
    """libero_10 task 9, seed 31 attempt 2: gripped upright and leaned at the doorway's mouth, the mug was let go
    tilted 46 degrees, at its tipping angle, and fell back out (the door then shut in front of it). Gripped with the
    fingers already leaning, it hangs upright in the leaned hand and is let go nearly upright."""
    import numpy as np

    from tempovla.expert import skills
    from tempovla.expert.geometry import GRIP_OPEN

    def tilt_deg(quat_wxyz: np.ndarray) -> float:
        """The angle (degrees) between a body's up axis and the world's vertical, from its quaternion (w, x, y, z)."""
        _, x, y, _ = quat_wxyz
        return float(np.degrees(np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0))))

    tilts: list[float] = []  # the mug's tilt (degrees) each time the hand holding it is told to open inside
    hold = skills.SkillExpert.hold

    def watched_hold(self: skills.SkillExpert, steps: int, *, gripper: float | None = None) -> None:
        mug = self.env.raw.obj_body_id["white_yellow_mug_1"]
        if gripper == GRIP_OPEN and self.gripper != GRIP_OPEN and self.scene.gripper_width() < 0.03:
            tilts.append(tilt_deg(self.env.sim.data.body_xquat[mug]))
        hold(self, steps, gripper=gripper)

    monkeypatch.setattr(skills.SkillExpert, "hold", watched_hold)
    result = _attempt("libero_10", 9, 31, 2, max_steps=1200)
    assert len(tilts) == 1 and tilts[0] < 20.0  # 46 when gripped upright
    assert result.success and len(result.actions) < 700


@needs_libero
@pytest.mark.sim
@pytest.mark.slow
def test_the_leaned_hand_rises_over_the_open_door_before_it_carries_the_mug_on(monkeypatch: pytest.MonkeyPatch) -> None:
    """libero_10 task 9, seed 31 attempt 13: on a way to the doorway's mouth that rose as it went, the leaned hand's
    far end met the open door's top edge, the carry stalled and the mug was let go in the air in front of the
    microwave. Now the hand first rises straight up over the door: with the mug in its fingers it only brushes the
    door, and the mug goes in."""
    from tempovla.expert import skills
    from tempovla.expert.geometry import GRIP_CLOSE

    touches: list[int] = []  # steps at which the hand's body touched the door with the mug in the fingers
    act = skills.SkillExpert._act

    def watched_act(self: skills.SkillExpert, action: object) -> None:
        act(self, action)  # type: ignore[arg-type]
        if self.gripper != GRIP_CLOSE or self.scene.gripper_width() < 0.01:
            return  # not holding anything (the door's swing pushes it with closed, empty fingers)
        m, d = self.env.sim.model, self.env.sim.data
        for i in range(d.ncon):
            pair = (d.contact[i].geom1, d.contact[i].geom2)
            names = {m.geom(g).name for g in pair}
            bodies = {m.body(m.geom_bodyid[g]).name for g in pair}
            if "gripper0_hand_collision" in names and any(b.startswith("microwave_1") and "door" in b for b in bodies):
                touches.append(len(self.rec.actions))
                return

    monkeypatch.setattr(skills.SkillExpert, "_act", watched_act)
    result = _attempt("libero_10", 9, 31, 13, max_steps=1200)
    assert len(touches) < 10  # a few brushes at the mouth; over 100 steps pressed on the door's edge before
    assert result.success
