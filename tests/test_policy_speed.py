"""Evidence that speed conditioning works: a tiny model trained briefly on synthetic reach demos scales its predicted
per-step translation with the commanded speed, on held-out demonstrations (docs/policy.md has the full-size table)."""

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

from tempovla.data.episodes import write_episodes  # noqa: E402
from tempovla.policy.config import PRESETS, ModelConfig, TrainConfig  # noqa: E402
from tempovla.policy.speed_probe import speed_magnitudes  # noqa: E402
from tempovla.policy.synthetic import reach_episodes  # noqa: E402
from tempovla.policy.train import load_policy, prepare_data, train  # noqa: E402

pytestmark = pytest.mark.policy
SPEEDS = (0.5, 0.75, 1.0, 1.25, 1.5)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = tmp_path_factory.mktemp("speed") / "reach.hdf5"
    write_episodes(path, reach_episodes(48, seed=0), compression=None)
    return path


@pytest.fixture
def one_thread():
    # Faster for a model this small, and immune to a machine busy with other work.
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def trained_ratios(data, run, conditioning, steps, speeds=SPEEDS, **model_kw):
    tiny = PRESETS["tiny"]
    model_cfg = ModelConfig(conditioning=conditioning, **{**tiny.model, **model_kw})
    train_cfg = TrainConfig(
        **{**tiny.train, "data": str(data), "speeds": speeds, "steps": steps, "holdout": 4, "log_every": steps}
    )
    train(train_cfg, model_cfg, run, progress=False)
    _, held, layout = prepare_data(train_cfg, model_cfg)
    result = speed_magnitudes(load_policy(run), held, SPEEDS, layout, num_obs=128)
    return {r["speed"]: r["magnitude_ratio"] for r in result["per_speed"]}


def test_a_briefly_trained_tiny_model_follows_the_commanded_speed(data, tmp_path, one_thread):
    ratios = trained_ratios(data, tmp_path / "mod", "modulation", 150, d_model=32, expert_layers=1)
    values = [ratios[s] for s in SPEEDS]
    assert values == sorted(values), ratios  # faster command, larger steps
    assert ratios[0.5] == pytest.approx(0.5, rel=0.2) and ratios[1.5] == pytest.approx(1.5, rel=0.2), ratios


@pytest.mark.slow
@pytest.mark.parametrize("conditioning", ["text", "modulation", "soft_prompt"])
def test_each_scheme_is_within_10_percent_of_the_commanded_speed(data, tmp_path, one_thread, conditioning):
    ratios = trained_ratios(data, tmp_path / conditioning, conditioning, 300)
    for s in SPEEDS:
        assert ratios[s] == pytest.approx(s, rel=0.1), (conditioning, ratios)


@pytest.mark.slow
def test_the_single_speed_baseline_does_not_follow_the_command(data, tmp_path, one_thread):
    # the one speed-range rule (policy.config.resolve_speed): a run trained on 1x only refuses another speed, and a
    # run that clamps answers it with its 1x chunk, exactly (the prompt's words alone never changed its magnitude:
    # docs/policy.md, measured before the rule)
    with pytest.raises(ValueError, match=r"speed 0\.5 is outside the policy's training range \[1, 1\]"):
        trained_ratios(data, tmp_path / "base", "text", 300, speeds=(1.0,))
    ratios = trained_ratios(data, tmp_path / "clamped", "text", 300, speeds=(1.0,), out_of_range="clamp")
    assert all(r == pytest.approx(1.0, abs=1e-6) for r in ratios.values()), ratios
