"""Online VSTA samples: fresh re-timing every draw, reproducible per index, masked padding, loud bad input."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from tempovla.data.episodes import Episode  # noqa: E402
from tempovla.policy.dataset import (  # noqa: E402
    StepBatchSampler,
    VSTADataset,
    compute_stats,
    prepare_demos,
    split_holdout,
)
from tempovla.policy.synthetic import reach_episodes  # noqa: E402
from tempovla.retime import ActionLayout  # noqa: E402

pytestmark = pytest.mark.policy
LAYOUT = ActionLayout.preset("libero")


@pytest.fixture(scope="module")
def demos():
    return prepare_demos(reach_episodes(6, seed=1), LAYOUT)


def same(a, b):
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_a_sample_is_a_pure_function_of_seed_and_index(demos):
    ds = VSTADataset(demos, (0.5, 1.0, 1.5), LAYOUT, 10, seed=3)
    again = VSTADataset(demos, (0.5, 1.0, 1.5), LAYOUT, 10, seed=3)
    assert all(same(ds[i], again[i]) for i in (0, 5, 123))
    assert same(ds[7], ds[7])  # drawing others in between changes nothing
    other = VSTADataset(demos, (0.5, 1.0, 1.5), LAYOUT, 10, seed=4)
    assert not same(ds[7], other[7])


def test_item_shapes_and_types(demos):
    item = VSTADataset(demos, (1.25,), LAYOUT, 10)[0]
    assert item["state"].shape == (10,) and item["state"].dtype == np.float32
    assert item["actions"].shape == (10, 7) and item["actions"].dtype == np.float32
    assert item["action_mask"].shape == (10,) and item["action_mask"].dtype == bool and item["action_mask"][0]
    assert item["noise"].shape == (10, 7) and 0 <= item["time"] < 1
    assert item["speed"] == np.float32(1.25) and item["instruction"].startswith("lift the")


def test_at_1x_the_target_is_the_next_h_source_actions_and_padding_is_masked(demos):
    ds = VSTADataset(demos, (1.0,), LAYOUT, 10)
    saw_padding = False
    for i in range(300):
        item = ds[i]
        d = demos[item["demo"]]
        src = int(item["source"])
        n = min(10, len(d.actions) - src)
        np.testing.assert_array_equal(item["state"], d.states[src])
        np.testing.assert_allclose(item["actions"][:n], d.actions[src : src + n], rtol=0, atol=1e-7)
        assert item["action_mask"].tolist() == [True] * n + [False] * (10 - n)
        saw_padding |= n < 10
    assert saw_padding


def test_fresh_offsets_make_every_source_frame_an_observation(demos):
    one = demos[:1]
    ds = VSTADataset(one, (1.5,), LAYOUT, 10, seed=0)
    sources = {int(ds[i]["source"]) for i in range(1500)}
    assert len(sources) >= 0.9 * len(one[0].actions)


def test_retimed_targets_move_s_times_farther_per_step(demos):
    def mean_step(speed):
        ds = VSTADataset(demos, (speed,), LAYOUT, 10, seed=0)
        mags = []
        for i in range(600):
            it = ds[i]
            mags.append(np.linalg.norm(it["actions"][it["action_mask"], :3], axis=1).mean())
        return np.mean(mags)

    base = mean_step(1.0)
    assert mean_step(1.5) / base == pytest.approx(1.5, rel=0.1)
    assert mean_step(0.5) / base == pytest.approx(0.5, rel=0.1)


def test_step_sampler_splits_the_global_batch_and_resumes():
    full = list(StepBatchSampler(8, 3))
    assert full == [list(range(0, 8)), list(range(8, 16)), list(range(16, 24))]
    r0, r1 = list(StepBatchSampler(8, 3, rank=0, world_size=2)), list(StepBatchSampler(8, 3, rank=1, world_size=2))
    assert [a + b for a, b in zip(r0, r1, strict=True)] == full
    assert list(StepBatchSampler(8, 3, start_step=2)) == full[2:]
    with pytest.raises(ValueError, match="not divisible"):
        StepBatchSampler(7, 3, world_size=2)


def test_worker_count_does_not_change_the_batches(demos):
    ds = VSTADataset(demos, (0.5, 1.5), LAYOUT, 10)
    b0 = next(iter(torch.utils.data.DataLoader(ds, batch_sampler=StepBatchSampler(6, 1), num_workers=0)))
    b2 = next(iter(torch.utils.data.DataLoader(ds, batch_sampler=StepBatchSampler(6, 1), num_workers=1)))
    assert b0["instruction"] == b2["instruction"]
    assert all(torch.equal(b0[k], b2[k]) for k in b0 if k != "instruction")


def test_bad_input_is_a_one_line_error_naming_it():
    good = reach_episodes(2)
    wide = Episode("demo_9", np.zeros((20, 14)), {"state": np.zeros((20, 3))})
    with pytest.raises(ValueError, match=r"'demo_9' actions has width 14, layout 'libero' expects 7"):
        prepare_demos([*good, wide], LAYOUT)
    with pytest.raises(ValueError, match="'demo_x' has neither obs/state nor states"):
        prepare_demos([Episode("demo_x", np.zeros((20, 7)))], LAYOUT)
    narrow = Episode("demo_n", good[0].actions, {"state": np.zeros((len(good[0]), 3))})
    with pytest.raises(ValueError, match="state width 3"):
        prepare_demos([good[0], narrow], LAYOUT)
    with pytest.raises(ValueError, match="no obs/agentview_rgb"):
        prepare_demos(good, LAYOUT, image_keys=("agentview_rgb",))


def test_holdout_and_stats(demos):
    train, held = split_holdout(demos, 1)
    assert len(held) == 2 and len(train) == 4  # the last demo of each of the two tasks
    assert {d.instruction for d in held} == {"lift the red block", "lift the blue block"}
    stats = compute_stats(train)
    assert stats["state.mean"].shape == (10,) and stats["action.std"].shape == (7,)
    with pytest.raises(ValueError, match="cannot hold out 3"):
        split_holdout(demos, 3)
