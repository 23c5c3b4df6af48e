"""An episode is a function of its stored start state: nothing a stored MuJoCo state does not hold (the fixtures'
placement in the model, numpy's global RNG) may change what a reset or a replay simulates."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("libero.libero", reason="needs the sim extra: pip install -e '.[sim]'")

from tempovla.sim.env import make_env

pytestmark = pytest.mark.sim

# libero_spatial task 4: the bowl starts inside the cabinet's top drawer; the cabinet and the stove are fixtures
SUITE, TASK = "libero_spatial", 4


@pytest.fixture(scope="module")
def env():
    e = make_env(SUITE, TASK)
    yield e
    e.close()


def _fixture_poses(env) -> np.ndarray:
    m = env.sim.model
    ids = [m.body_name2id(f.root_body) for f in env.raw.fixtures_dict.values()]
    return np.concatenate([np.array(m.body_pos[ids]).ravel(), np.array(m.body_quat[ids]).ravel()])


def test_fixtures_stand_where_they_stood_whatever_the_global_rng(env) -> None:
    """LIBERO's reset writes each fixture's pose into the model from numpy's global RNG; the wrapper pins it."""
    start = env.sample_init_state(3)
    poses = []
    for rng_seed in (0, 1, 12345):
        np.random.seed(rng_seed)  # noqa: NPY002 - what LIBERO's samplers read
        env.reset(start)
        poses.append(_fixture_poses(env))
        np.testing.assert_array_equal(env.get_sim_state(), start)
    assert len(env.raw.fixtures_dict) >= 2
    for p in poses[1:]:
        np.testing.assert_array_equal(p, poses[0])
    env.sample_init_state(4)  # a sampled placement puts them at the same spot too
    np.testing.assert_array_equal(_fixture_poses(env), poses[0])


def test_a_random_episode_reproduces_after_other_resets(env) -> None:
    """The same start and actions give the same states after resets that moved numpy's global RNG on."""
    start = env.sample_init_state(5)
    rng = np.random.default_rng(0)
    actions = np.clip(rng.normal(0, 0.5, (20, 7)), -1, 1)

    def run() -> np.ndarray:
        env.reset(start, settle_steps=2)
        out = [env.get_sim_state()]
        for a in actions:
            env.step(a)
            out.append(env.get_sim_state())
        return np.array(out)

    first = run()
    np.random.seed(99)  # noqa: NPY002
    env.sample_init_state(6)
    env.reset(env.sample_init_state(7))
    np.testing.assert_array_equal(run(), first)


@pytest.mark.slow
def test_a_second_attempt_replays_alone_in_a_fresh_env() -> None:
    """generate's situation: attempt 1 recorded after attempt 0 in one env, then replayed open-loop from its stored
    start (init_state plus the settle steps) in a fresh env: every recorded state is reproduced bit for bit."""
    from tempovla.expert.generate import episode_rng, placement_seed
    from tempovla.expert.run import run_expert

    rec = make_env(SUITE, TASK)
    try:
        runs = []
        for attempt in range(2):
            start = rec.sample_init_state(placement_seed(0, TASK, attempt))
            runs.append((start, run_expert(rec, start, episode_rng(0, TASK, attempt), max_steps=80)))
    finally:
        rec.close()
    start, res = runs[1]
    assert len(res.actions) > 20
    fresh = make_env(SUITE, TASK)
    try:
        fresh.reset(start, settle_steps=10)
        for i, a in enumerate(res.actions):
            np.testing.assert_array_equal(fresh.get_sim_state(), res.states[i], err_msg=f"state {i}")
            fresh.step(a)
    finally:
        fresh.close()


def test_an_object_sampled_on_a_fixture_lands_on_it() -> None:
    """libero_spatial task 7 starts its bowl on the stove: a fresh placement must put it there, at every reset
    (LIBERO's site offset counted the fixture's previous placement twice after a soft reset)."""
    from tempovla.expert.scene import Scene

    e = make_env("libero_spatial", 7)
    try:
        scene = Scene(e)
        for seed in (0, 1):
            e.reset(e.sample_init_state(seed), settle_steps=10)
            blo, bhi = scene.box("akita_black_bowl_1")
            slo, shi = scene.box("flat_stove_1")
            centre = (blo + bhi) / 2.0
            assert slo[0] < centre[0] < shi[0] and slo[1] < centre[1] < shi[1], (centre, slo, shi)
            assert abs(blo[2] - shi[2]) < 0.05, (blo, shi)
    finally:
        e.close()
