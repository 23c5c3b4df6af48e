"""Training: the LR schedule, atomic checkpoints, bit-exact resume, the CLI, and one-line errors on bad input."""

import argparse
import itertools
import json
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("safetensors")
pytest.importorskip("transformers")

from safetensors.torch import load_file  # noqa: E402

from tempovla.data.episodes import Episode, write_episodes  # noqa: E402
from tempovla.policy.cli import add_train_arguments, build_configs, run_train  # noqa: E402
from tempovla.policy.config import ModelConfig, TrainConfig  # noqa: E402
from tempovla.policy.synthetic import reach_episodes  # noqa: E402
from tempovla.policy.train import checkpoints, ema_decay_at, load_policy, lr_at, run_config, train  # noqa: E402

pytestmark = pytest.mark.policy
MODEL = dict(d_model=32, num_heads=4, prefix_layers=1, expert_layers=1, mod_hidden=16, max_text_tokens=16)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "reach.hdf5"
    write_episodes(path, reach_episodes(6, seed=2), compression=None)
    return path


def configs(data, conditioning="soft_prompt", **train_kw):
    kw = dict(
        data=str(data),
        speeds=(0.5, 1.0, 1.5),
        steps=4,
        batch_size=8,
        lr=1e-3,
        warmup_steps=2,
        min_lr=1e-5,
        log_every=1,
        seed=5,
    )
    return ModelConfig(conditioning=conditioning, **MODEL), TrainConfig(**{**kw, **train_kw})


def parse(*argv):
    p = argparse.ArgumentParser()
    add_train_arguments(p)
    return p.parse_args(list(argv))


def test_lr_schedule_warms_up_then_decays_to_the_minimum():
    cfg = TrainConfig(data="x", steps=100, lr=1.0, min_lr=0.01, warmup_steps=10)
    lrs = [lr_at(k, cfg) for k in range(100)]
    assert lrs[0] == pytest.approx(0.1) and lrs[9] == pytest.approx(1.0)
    assert all(a >= b for a, b in itertools.pairwise(lrs[9:]))
    assert lr_at(100, cfg) == pytest.approx(0.01)


def test_two_steps_then_resume_two_equals_four_straight(data, tmp_path):
    model_cfg, train_cfg = configs(data)
    train(train_cfg, model_cfg, tmp_path / "straight", progress=False)
    train(train_cfg, model_cfg, tmp_path / "split", stop_after=2, progress=False)
    assert [c.name for c in checkpoints(tmp_path / "split")] == ["step_000002"]
    train(train_cfg, model_cfg, tmp_path / "split", resume=True, progress=False)
    a, b = checkpoints(tmp_path / "straight")[-1], checkpoints(tmp_path / "split")[-1]
    assert a.name == b.name == "step_000004"
    for name in ("model.safetensors", "optimizer.safetensors"):
        ta, tb = load_file(a / name), load_file(b / name)
        assert ta.keys() == tb.keys() and len(ta) > 10
        for key in ta:
            assert torch.equal(ta[key], tb[key]), f"{name}:{key} differs after resume"
    assert any(k.endswith("::exp_avg_sq") for k in load_file(a / "optimizer.safetensors"))
    log = [json.loads(line) for line in (tmp_path / "split" / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2, 3, 4]
    assert {"loss", "lr", "samples_per_s", "grad_norm"} <= log[0].keys()
    straight = [json.loads(line)["loss"] for line in (tmp_path / "straight" / "log.jsonl").read_text().splitlines()]
    assert straight == [r["loss"] for r in log]


def test_ema_is_the_saved_policy_resumes_bit_exactly_and_follows_its_recursion(data, tmp_path):
    model_cfg, train_cfg = configs(data, "modulation", ema_decay=0.9)
    train(train_cfg, model_cfg, tmp_path / "straight", progress=False)
    train(train_cfg, model_cfg, tmp_path / "split", stop_after=2, progress=False)
    train(train_cfg, model_cfg, tmp_path / "split", resume=True, progress=False)
    a, b = checkpoints(tmp_path / "straight")[-1], checkpoints(tmp_path / "split")[-1]
    for name in ("model.safetensors", "live.safetensors", "optimizer.safetensors"):
        ta, tb = load_file(a / name), load_file(b / name)
        assert ta.keys() == tb.keys() and all(torch.equal(ta[k], tb[k]) for k in ta), f"{name} differs after resume"
    # The average by hand from the live weights of steps 0..4 (one checkpoint per step), against the saved average.
    steps = tmp_path / "each"
    train(TrainConfig(**{**train_cfg.to_dict(), "save_every": 1}), model_cfg, steps, progress=False)
    from tempovla.policy.model import TempoPolicy

    torch.manual_seed(train_cfg.seed)  # the initial weights, as train builds them
    init = {n: p.detach().clone() for n, p in TempoPolicy(run_config(steps)[0]).named_parameters()}
    live = [load_file(c / "live.safetensors") for c in checkpoints(steps)]
    average, saved = dict(init), load_file(checkpoints(steps)[-1] / "model.safetensors")
    for done, weights in enumerate(live, start=1):
        d = ema_decay_at(done, 0.9)
        average = {n: d * v + (1 - d) * weights[n] for n, v in average.items()}
    for name, value in average.items():
        torch.testing.assert_close(saved[name], value, rtol=1e-6, atol=1e-7)
    assert not torch.equal(saved["action_out.weight"], live[-1]["action_out.weight"])
    assert torch.equal(saved["normalizer.state_mean"], live[-1]["normalizer.state_mean"])
    policy = load_policy(steps)
    assert torch.equal(policy.state_dict()["action_out.weight"], saved["action_out.weight"])


def test_ema_decay_warms_up_and_bad_decays_are_refused():
    assert ema_decay_at(0, 0.999) == pytest.approx(0.1) and ema_decay_at(90, 0.999) == pytest.approx(0.91)
    assert ema_decay_at(10**6, 0.999) == 0.999
    for bad in (1.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="ema_decay must be in"):
            TrainConfig(data="x", ema_decay=bad)


def test_checkpoint_round_trip_and_bad_checkpoints(data, tmp_path):
    model_cfg, train_cfg = configs(data, "modulation", steps=2)
    train(train_cfg, model_cfg, tmp_path / "run", progress=False)
    policy = load_policy(tmp_path / "run")
    assert policy.config.conditioning == "modulation" and policy.config.state_dim == 10
    stats = load_file(checkpoints(tmp_path / "run")[-1] / "model.safetensors")
    assert torch.equal(policy.normalizer.action_std, stats["normalizer.action_std"])
    a = policy.sample_actions({"state": np.zeros(10, np.float32), "instruction": "lift the red block"}, speed=1.0)
    assert a.shape == (1, 10, 7)

    ckpt = checkpoints(tmp_path / "run")[-1] / "model.safetensors"
    blob = ckpt.read_bytes()
    ckpt.write_bytes(blob[: len(blob) // 2])
    with pytest.raises(ValueError, match=r"model.safetensors: truncated or corrupt checkpoint"):
        load_policy(tmp_path / "run")
    ckpt.write_bytes(blob)

    # Another config's checkpoint: same files, a different model.
    cfg_path = tmp_path / "run" / "config.json"
    cfg = json.loads(cfg_path.read_text())
    cfg["model"]["d_model"] = 64
    cfg_path.write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match=r"model.safetensors: .*shape"):
        load_policy(tmp_path / "run")
    cfg["model"]["d_model"] = 32
    cfg["model"]["conditioning"] = "text"
    cfg_path.write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match=r"model.safetensors: unexpected key 'speed_mod"):
        load_policy(tmp_path / "run")

    state = load_file(ckpt)
    del state["normalizer.state_std"]
    from safetensors.torch import save_file

    save_file(state, str(ckpt))
    cfg["model"]["conditioning"] = "modulation"
    cfg_path.write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match=r"missing key 'normalizer.state_std'"):
        load_policy(tmp_path / "run")
    cfg_path.write_text("{")
    with pytest.raises(ValueError, match=r"config\.json: truncated or corrupt JSON"):
        load_policy(tmp_path / "run")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--conditioning", "soft_promt"], "unknown conditioning 'soft_promt' (did you mean 'soft_prompt'?)"),
        (["--speeds", "0,1"], "speed '0' in '0,1' is not a finite number > 0"),
        (["--speeds", "1,nan"], "speed 'nan' in '1,nan' is not a finite number > 0"),
        (["--speeds", "-0.5"], "speed '-0.5' in '-0.5' is not a finite number > 0"),
        (["--speeds", ","], "no speeds given"),
        (["--preset", "tinny"], "unknown preset 'tinny' (did you mean 'tiny'?)"),
        (["--out-of-range", "clip"], "unknown out_of_range policy 'clip'"),
    ],
)
def test_bad_options_are_one_line_errors(argv, message):
    with pytest.raises(ValueError) as err:
        build_configs(parse("--out", "x", *argv))
    assert message in str(err.value) and "\n" not in str(err.value)


def test_bad_data_and_runs_are_one_line_errors(data, tmp_path):
    wide = tmp_path / "wide.hdf5"
    write_episodes(wide, [Episode("demo_0", np.zeros((30, 14)), {"state": np.zeros((30, 4))})])
    with pytest.raises(ValueError, match=r"actions has width 14, layout 'libero' expects 7"):
        run_train(parse("--data", str(wide), "--out", str(tmp_path / "r0"), "--steps", "1", "--no-progress"))
    with pytest.raises(ValueError, match="--out RUN is required"):
        run_train(parse("--data", str(data)))
    model_cfg, train_cfg = configs(data, "text", steps=1)
    train(train_cfg, model_cfg, tmp_path / "r1", progress=False)
    with pytest.raises(ValueError, match="already holds a run"):
        train(train_cfg, model_cfg, tmp_path / "r1", progress=False)
    with pytest.raises(ValueError, match=r"--conditioning modulation differs from the resumed run's 'text'"):
        run_train(parse("--resume", str(tmp_path / "r1"), "--conditioning", "modulation", "--no-progress"))
    with pytest.raises(ValueError, match=r"nothing to resume|not found"):
        run_train(parse("--resume", str(tmp_path / "nope"), "--no-progress"))


def test_cli_subprocess_trains_a_tiny_run(data, tmp_path):
    run = tmp_path / "cli"
    cmd = [
        sys.executable,
        "-m",
        "tempovla.policy.train",
        "--data",
        str(data),
        "--preset",
        "tiny",
        "--steps",
        "3",
        "--batch-size",
        "8",
        "--speeds",
        "0.75,1,1.25",
        "--conditioning",
        "modulation",
        "--out",
        str(run),
        "--log-every",
        "1",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "samples/s" in res.stderr and "loss" in res.stderr
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["format"] == "tempovla.policy" and cfg["version"] == 1
    assert cfg["model"]["speed_anchors"] == [0.75, 1.0, 1.25] and cfg["train"]["steps"] == 3
    assert len((run / "log.jsonl").read_text().splitlines()) == 3


def test_the_entry_point_prints_one_line_and_exits_2_on_bad_input(data, tmp_path, capsys):
    from tempovla.policy.cli import train_main as main

    assert main(["--data", str(data), "--out", str(tmp_path / "b"), "--conditioning", "txt"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    expected = "error: unknown conditioning 'txt' (did you mean 'text'?); expected one of text, modulation, soft_prompt"
    assert err == [expected]


def test_the_cli_module_does_not_import_torch():
    code = "import sys, tempovla.policy, tempovla.policy.cli; assert 'torch' not in sys.modules, 'torch imported'"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr


def test_the_layout_sets_the_action_width():
    from tempovla.policy.cli import add_train_arguments, build_configs

    parser = argparse.ArgumentParser()
    add_train_arguments(parser)
    model_cfg, train_cfg = build_configs(parser.parse_args(["--layout", "joint_velocity", "--preset", "tiny"]))
    assert model_cfg.action_dim == 8 and train_cfg.layout == "joint_velocity"
    model_cfg, _ = build_configs(parser.parse_args(["--preset", "tiny"]))
    assert model_cfg.action_dim == 7


def test_a_run_records_its_camera_size_and_eval_renders_at_it(tmp_path):
    from tempovla.eval.jobs import policy_facts

    cams = tmp_path / "cams.hdf5"
    write_episodes(cams, reach_episodes(4, seed=3, image_size=24), compression=None)
    model_cfg, train_cfg = configs(cams, "text", steps=1)
    model_cfg = ModelConfig.from_dict({**model_cfg.to_dict(), "image_keys": ("agentview_rgb",)})
    train(train_cfg, model_cfg, tmp_path / "r", progress=False)
    assert run_config(tmp_path / "r")[0].image_size == 24
    assert policy_facts(tmp_path / "r")["image_size"] == 24
    plain = tmp_path / "plain.hdf5"
    write_episodes(plain, reach_episodes(2, seed=3), compression=None)
    model_cfg, train_cfg = configs(plain, "text", steps=1)
    train(train_cfg, model_cfg, tmp_path / "s", progress=False)  # state only: no size, eval renders LIBERO's 128
    assert run_config(tmp_path / "s")[0].image_size == 0 and policy_facts(tmp_path / "s")["image_size"] is None


def test_camera_images_of_two_sizes_are_a_one_line_error(tmp_path):
    mixed = tmp_path / "mixed.hdf5"
    eps = reach_episodes(1, seed=3, image_size=24) + reach_episodes(1, seed=4, image_size=16)
    eps[1] = Episode("demo_1", eps[1].actions, eps[1].obs, None, eps[1].attrs)  # two names in one file
    write_episodes(mixed, eps, compression=None)
    model_cfg, train_cfg = configs(mixed, "text", steps=1)
    model_cfg = ModelConfig.from_dict({**model_cfg.to_dict(), "image_keys": ("agentview_rgb",)})
    with pytest.raises(ValueError, match=r"square and of one size .* agentview_rgb 16x16, agentview_rgb 24x24"):
        train(train_cfg, model_cfg, tmp_path / "r", progress=False)
