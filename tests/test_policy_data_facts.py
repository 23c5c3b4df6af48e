"""A run records its training data's facts when it is trained (data_facts.json): the realised Data Ratio per training
speed, with the run's own seed and split, and the states its demonstrations started from, exactly."""

import json
from types import SimpleNamespace

import numpy as np
import pytest

from tempovla.data.episodes import Episode
from tempovla.policy.data_facts import FILE, data_ratios, read_data_facts, start_states, write_data_facts
from tempovla.policy.synthetic import reach_episodes
from tempovla.retime import ActionLayout
from tempovla.retime.stats import dataset_stats


def _episode(name, init=None, states=None, **attrs):
    actions = np.zeros((3, 7))
    if init is not None:
        attrs["init_state"] = np.asarray(init)
    return Episode(name, actions, {}, None if states is None else np.asarray(states, float), attrs, {})


def test_start_states_prefer_the_recorded_initial_state_and_group_by_task_and_width():
    third = 1 / 3  # not a short decimal: the JSON round trip below must keep every bit
    eps = [
        _episode("a", init=[third, 2.0], states=[[9.0, 9.0]] * 3, suite="libero_object", task_index=0),
        _episode("b", states=[[5.0, 6.0]] * 3, suite="libero_object", task_index=0),
        _episode("c", states=[[1.0, 2.0, 3.0]] * 3),
        _episode("d"),  # neither: left out
    ]
    starts = start_states(eps)
    assert set(starts) == {("libero_object", 0, 2), ("", -1, 3)}
    np.testing.assert_array_equal(starts[("libero_object", 0, 2)], [[third, 2.0], [5.0, 6.0]])


def test_the_data_ratio_is_the_identity_at_1x_and_the_stats_of_the_other_speeds_in_order():
    actions = [e.actions for e in reach_episodes(4, seed=3)]
    got = data_ratios(actions, "libero", (0.5, 1.0, 1.5), mode="exact", seed=4)
    stats = dataset_stats(actions, ActionLayout.preset("libero"), [0.5, 1.5], mode="exact", seed=4, tempo=False)
    assert list(got) == [0.5, 1.0, 1.5] and got[1.0] == 1.0
    assert [got[0.5], got[1.5]] == [row["data_ratio"] for row in stats["speeds"]]


def test_facts_are_written_atomically_and_read_back_exactly(tmp_path):
    eps = [_episode("a", init=[1 / 3, 2.0], suite="libero_object", task_index=1)]
    cfg = SimpleNamespace(data="d", layout="libero", speeds=(1.0, 1.25), retime_mode="exact", seed=2)
    train_actions = [e.actions for e in reach_episodes(2, seed=1)]
    write_data_facts(tmp_path, eps, train_actions, cfg)
    assert [p.name for p in tmp_path.iterdir()] == [FILE]  # no temporary left beside it
    facts = read_data_facts(tmp_path)
    assert facts["data_ratio"] == data_ratios(train_actions, "libero", (1.0, 1.25), mode="exact", seed=2)
    assert facts["start_states"][("libero_object", 1, 2)].tolist() == [[1 / 3, 2.0]]
    assert read_data_facts(tmp_path / "elsewhere") is None  # an older run: nothing recorded
    (tmp_path / FILE).write_text(json.dumps({"format": "x", "version": 1}))
    with pytest.raises(ValueError, match=r"data_facts\.json: format 'x' version 1, this tempovla reads"):
        read_data_facts(tmp_path)
    (tmp_path / FILE).write_text('{"format": ')
    with pytest.raises(ValueError, match="truncated or corrupt JSON"):
        read_data_facts(tmp_path)


def test_training_records_the_facts_of_its_own_split_and_seed(tmp_path):
    pytest.importorskip("torch")
    from tempovla.data.episodes import write_episodes
    from tempovla.policy.config import ModelConfig, TrainConfig
    from tempovla.policy.train import train

    data = tmp_path / "reach.hdf5"
    episodes = reach_episodes(6, seed=2)
    write_episodes(data, episodes, compression=None)
    model = ModelConfig(d_model=32, num_heads=4, prefix_layers=1, expert_layers=1, mod_hidden=16, max_text_tokens=16)
    cfg = TrainConfig(data=str(data), speeds=(0.5, 1.0, 1.5), steps=1, batch_size=4, warmup_steps=1, seed=5, holdout=1)
    train(cfg, model, tmp_path / "run", progress=False)
    raw = json.loads((tmp_path / "run" / FILE).read_text())
    # one task in the file (write_episodes keeps file-level attributes only, not the synthetic instructions): the
    # last demonstration is held out, the first five train
    assert raw["episodes"] == 6 and raw["train_episodes"] == 5 and raw["seed"] == 5
    kept = [e.actions for e in episodes[:5]]
    expected = data_ratios(kept, "libero", (0.5, 1.0, 1.5), mode="exact", seed=5)
    assert read_data_facts(tmp_path / "run")["data_ratio"] == expected
