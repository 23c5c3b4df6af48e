"""Property tests of the re-timing invariants over random trajectories, speeds and layouts."""

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tempovla.retime import ActionLayout, additive_motion, retime, segment
from tempovla.retime.rotations import from_rotvec

LAYOUTS = ["libero", "bimanual_eef", "joint_velocity", "eef_delta_no_gripper", "eef_delta_quat"]


def random_actions(layout: ActionLayout, rng: np.random.Generator, t: int) -> np.ndarray:
    """Piecewise-smooth random actions of any layout, with occasional pauses and gripper switches."""
    out = np.zeros((t, layout.dim))
    n_pieces = int(rng.integers(1, 8))
    cuts = np.sort(rng.choice(np.arange(1, t), size=min(n_pieces - 1, t - 1), replace=False)) if t > 1 else []
    edges = np.concatenate([[0], cuts, [t]]).astype(int)
    for lo, hi in itertools.pairwise(edges):
        paused = rng.random() < 0.15
        for part in layout.parts:
            n = hi - lo
            if part.kind == "gripper":
                out[lo:hi, part.cols] = rng.choice([-1.0, 1.0])
            elif part.kind == "rotation":
                rv = 0.0 if paused else rng.normal(scale=0.1, size=3) + rng.normal(scale=0.01, size=(n, 3))
                out[lo:hi, part.cols] = from_rotvec(np.broadcast_to(rv, (n, 3)).copy(), part.rotation)
            else:
                v = 0.0 if paused else rng.normal(scale=0.5, size=part.width)
                out[lo:hi, part.cols] = v + (0 if paused else rng.normal(scale=0.05, size=(n, part.width)))
    return out


@settings(max_examples=150, deadline=None)
@given(
    layout_name=st.sampled_from(LAYOUTS),
    seed=st.integers(0, 2**32 - 1),
    t=st.integers(1, 300),
    speed=st.floats(0.25, 4.0),
    mode=st.sampled_from(["exact", "paper"]),
)
def test_invariants(layout_name, seed, t, speed, mode):
    layout = ActionLayout.preset(layout_name)
    rng = np.random.default_rng(seed)
    a = random_actions(layout, rng, t)
    bounds = segment(a, layout)
    r = retime(a, speed, layout, rng=rng, mode=mode, boundaries=bounds)
    n = len(r.actions)

    # Shapes and bookkeeping.
    assert r.actions.shape == (n, layout.dim) and r.valid.shape == r.source.shape == (n,)
    assert r.time[0] == 0 and r.time[-1] == t and np.all(np.diff(r.time) > 0)
    np.testing.assert_array_equal(r.source[r.valid], r.time[:-1][r.valid])
    assert np.all(r.source[~r.valid] == -1)
    assert r.valid[0]
    np.testing.assert_array_equal(r.time[r.out_bounds], bounds)

    # Integrated motion of every segment preserved to round-off.
    before = additive_motion(a, layout)
    after = additive_motion(r.actions, layout)
    src = np.add.reduceat(before, bounds[:-1], axis=0)
    dst = np.add.reduceat(after, r.out_bounds[:-1], axis=0)
    scale = np.add.reduceat(np.abs(before), bounds[:-1], axis=0).max() + 1e-300
    assert np.abs(src - dst).max() / scale <= 1e-12

    # The gripper only ever takes values present in the input.
    for col in layout.gripper_columns:
        assert set(np.unique(r.actions[:, col])) <= set(np.unique(a[:, col]))

    # Exact mode: one step of slack per episode plus one per segment shorter than the speed.
    if mode == "exact":
        ideal = t / float(r.speed)
        short = int(np.sum(np.diff(bounds) < float(r.speed)))
        assert ideal - 1 <= n <= ideal + 1 + short


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), speed=st.floats(0.25, 4.0))
def test_exact_mode_ratio_within_one_percent_for_long_segments(seed, speed):
    layout = ActionLayout.preset("libero")
    rng = np.random.default_rng(seed)
    # LIBERO-length episodes (150-300 steps) made of segments of at least 10 frames.
    lengths = rng.integers(10, 60, size=8)
    a = np.concatenate([np.tile(np.concatenate([rng.normal(size=6), [1.0]]), (n, 1)) for n in lengths])[:300]
    bounds = np.concatenate([[0], np.cumsum(lengths)])
    bounds = np.append(bounds[bounds < len(a)], len(a))
    r = retime(a, speed, layout, rng=rng, boundaries=bounds)
    if len(r.actions) >= 100:
        assert abs(len(a) / len(r.actions) / float(r.speed) - 1) < 0.01
