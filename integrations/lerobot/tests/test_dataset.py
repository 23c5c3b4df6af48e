"""tempovla's LeRobot v3 export against LeRobot's own reader (and back), and online VSTA on a LeRobotDataset."""

import types

import numpy as np
import pytest
import torch
from lerobot.datasets import LeRobotDataset
from lerobot_policy_tempo import SmolVLATempoConfig, VSTADataset
from lerobot_policy_tempo.train_hook import install_train_hook, with_speed_step, wrap_datasets

from tempovla.data import read_episodes
from tempovla.retime import ActionLayout, retime, segment

FPS = 20


def test_an_export_reloads_in_lerobotdataset_with_identical_values(exported):
    root, eps = exported
    ds = LeRobotDataset("tempovla/libero_like", root=root)
    assert (ds.num_episodes, ds.num_frames, ds.fps) == (3, sum(len(e) for e in eps), FPS)
    i = 0
    for e, ep in enumerate(eps):
        for t in range(len(ep)):
            item = ds[i]
            assert int(item["episode_index"]) == e and int(item["frame_index"]) == t and int(item["index"]) == i
            assert torch.equal(item["action"], torch.from_numpy(ep.actions[t].astype(np.float32)))
            assert torch.equal(item["observation.state"], torch.from_numpy(ep.obs["state"][t]))
            img = torch.from_numpy(ep.obs["agentview_rgb"][t]).permute(2, 0, 1).float() / 255
            assert torch.equal(item["observation.images.agentview_rgb"], img)
            # Stored as float64 (tempovla's reader returns it exactly); LeRobot's item transform casts to float32.
            assert torch.equal(item["sim_state"], torch.from_numpy(ep.states[t].astype(np.float32)))
            assert item["task"] == ep.attrs["language_instruction"]
            assert float(item["timestamp"]) == pytest.approx(t / FPS)
            i += 1
    actions = np.concatenate([e.actions for e in eps])
    np.testing.assert_allclose(ds.meta.stats["action"]["mean"], actions.mean(0), rtol=1e-6)
    np.testing.assert_allclose(ds.meta.stats["action"]["std"], actions.std(0), rtol=1e-6)
    assert ds.meta.stats["observation.images.agentview_rgb"]["mean"].shape == (3, 1, 1)


def test_a_dataset_lerobot_wrote_reads_back_identically(tmp_path):
    feats = {
        "observation.state": {"dtype": "float32", "shape": (4,), "names": None},
        "action": {"dtype": "float32", "shape": (7,), "names": None},
        "observation.images.cam": {"dtype": "image", "shape": (8, 6, 3), "names": ["height", "width", "channels"]},
    }
    ds = LeRobotDataset.create(repo_id="x/ref", fps=10, features=feats, root=tmp_path / "ref", use_videos=False)
    rng = np.random.default_rng(0)
    frames = []
    for e in range(2):
        frames.append([])
        for _ in range(5 + e):
            f = {
                "observation.state": rng.normal(size=4).astype(np.float32),
                "action": rng.normal(size=7).astype(np.float32),
                "observation.images.cam": rng.integers(0, 256, (8, 6, 3), dtype=np.uint8),
            }
            ds.add_frame({**f, "task": f"task {e}"})
            frames[-1].append(f)
        ds.save_episode()
    ds.finalize()
    back = read_episodes(tmp_path / "ref")
    assert [b.name for b in back] == ["episode_0", "episode_1"]
    for b, fs in zip(back, frames, strict=True):
        np.testing.assert_array_equal(b.actions, np.stack([f["action"] for f in fs]))
        # a dataset LeRobot wrote keeps LeRobot's own feature names (the "lerobot" observation naming)
        np.testing.assert_array_equal(b.obs["observation.state"], np.stack([f["observation.state"] for f in fs]))
        cams = np.stack([f["observation.images.cam"] for f in fs])
        np.testing.assert_array_equal(b.obs["observation.images.cam"], cams)
    assert [b.attrs["language_instruction"] for b in back] == ["task 0", "task 1"]
    assert {b.attrs["obs_names"] for b in back} == {"lerobot"}


def base_dataset(root, horizon=10):
    return LeRobotDataset(
        "tempovla/libero_like", root=root, delta_timestamps={"action": [k / FPS for k in range(horizon)]}
    )


def test_vsta_at_1x_is_the_base_dataset(exported):
    root, _ = exported
    base = base_dataset(root)
    vsta = VSTADataset(base, speeds=[1.0], seed=0)
    assert len(vsta) == len(base) and vsta.meta is base.meta and vsta.num_episodes == 3
    for i in (0, 5, 29, 30, 50, len(base) - 1):
        a, b = vsta[i], base[i]
        assert torch.equal(a["action"], b["action"]) and torch.equal(a["action_is_pad"], b["action_is_pad"])
        assert torch.equal(a["observation.state"], b["observation.state"]) and a["task"] == b["task"]
        assert a["observation.speed"].tolist() == [1.0]


def test_vsta_chunks_are_tempovla_retime_outputs(exported):
    root, eps = exported
    base = base_dataset(root)
    vsta = VSTADataset(base, speeds=[2.0], seed=3)
    layout = ActionLayout.preset("libero")
    for i in (3, 40, 70):
        row, speed, _, _ = vsta.sample(i)
        item = vsta[i]
        e, src = int(item["episode_index"]), int(item["frame_index"])
        assert int(base[row]["frame_index"]) == src and speed == 2.0
        rng = np.random.default_rng([3, i])
        rng.integers(1)  # the speed draw
        actions = eps[e].actions.astype(np.float32).astype(np.float64)
        r = retime(actions, 2.0, layout, rng=rng, boundaries=segment(actions, layout))
        j = int(np.flatnonzero(r.source == src)[0])
        n = len(r.actions[j : j + 10])
        np.testing.assert_allclose(item["action"][:n].numpy(), r.actions[j : j + 10], rtol=1e-6, atol=1e-7)
        assert item["action_is_pad"].tolist() == [False] * n + [True] * (10 - n)
        # The observation is the source frame's: its state matches the episode there.
        assert torch.equal(item["observation.state"], torch.from_numpy(eps[e].obs["state"][src]))
        assert abs(src - int(base[i]["frame_index"])) <= 2  # the valid step nearest row i's frame
    # At 2x a chunk covers twice the motion of the 1x chunk from the same frame.
    i = 12
    fast, slow = vsta[i], base[int(vsta.sample(i)[0])]
    ratio = fast["action"][:5, :3].abs().sum() / slow["action"][:5, :3].abs().sum()
    assert 1.6 < float(ratio) < 2.4


def test_fresh_draws_without_a_seed_and_bad_bases(exported):
    root, _ = exported
    vsta = VSTADataset(base_dataset(root), speeds=[0.5, 1.0, 1.5, 2.0])
    speeds = {float(vsta[7]["observation.speed"]) for _ in range(40)}
    assert len(speeds) > 1  # every draw re-samples the speed (and the re-timing offsets)
    with pytest.raises(ValueError, match="pass delta_timestamps"):
        VSTADataset(LeRobotDataset("tempovla/libero_like", root=root))
    shifted = LeRobotDataset("tempovla/libero_like", root=root, delta_timestamps={"action": [-0.05, 0, 0.05]})
    with pytest.raises(ValueError, match=r"got frame offsets \[-1, 0, 1\]"):
        VSTADataset(shifted)


def test_the_lerobot_train_hook_wraps_only_tempo_policies(exported, smolvla_kwargs):
    import lerobot.scripts.lerobot_train as lt

    assert install_train_hook() and getattr(lt.make_pre_post_processors, "_tempovla", False)
    wrapped = lt.make_train_eval_datasets, lt.make_pre_post_processors
    assert install_train_hook() and (lt.make_train_eval_datasets, lt.make_pre_post_processors) == wrapped  # once
    import lerobot.scripts.lerobot_eval as le

    assert install_train_hook() and getattr(le.make_pre_post_processors, "_tempovla", False)
    root, _ = exported
    base = base_dataset(root)
    cfg = types.SimpleNamespace(policy=SmolVLATempoConfig(**smolvla_kwargs))
    train, evaluation = wrap_datasets(cfg, base, None)
    assert isinstance(train, VSTADataset) and train.speeds == (0.5, 0.75, 1.0, 1.25, 1.5) and evaluation is None
    cfg.policy.vsta = False
    assert wrap_datasets(cfg, base, None)[0] is base
    assert wrap_datasets(types.SimpleNamespace(policy=object()), base, None)[0] is base


def test_a_pretrained_upstream_preprocessor_gets_the_speed_step(smolvla_kwargs):
    from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig
    from lerobot.policies.smolvla.processor_smolvla import make_smolvla_pre_post_processors
    from lerobot_policy_tempo.common import SpeedPromptStep

    upstream_pre, post = make_smolvla_pre_post_processors(SmolVLAConfig(**smolvla_kwargs), None)  # as if loaded
    n = len(upstream_pre.steps)
    pre, _ = with_speed_step(SmolVLATempoConfig(**smolvla_kwargs), upstream_pre, post)
    assert len(pre.steps) == n + 1 and isinstance(pre.steps[2], SpeedPromptStep)
    out = pre(
        {"observation.state": torch.zeros(9), "task": "pick up the milk", "observation.speed": torch.tensor([1.5])}
    )
    assert out["task"] == ["Perform the task at 1.5x speed. pick up the milk\n"]
    # Loaded again for evaluation at 0.75x: one step still, and it follows --policy.default_speed.
    pre, _ = with_speed_step(SmolVLATempoConfig(**smolvla_kwargs, default_speed=0.75), pre, post)
    assert len(pre.steps) == n + 1
    out = pre({"observation.state": torch.zeros(9), "task": "pick up the milk"})
    assert out["task"] == ["Perform the task at 0.75x speed. pick up the milk\n"]
    assert out["observation.speed"].tolist() == [[0.75]]


def test_vsta_batches_through_dataloader_workers(exported):
    # lerobot-train's default is 4 workers: the wrapper must pickle and draw in worker processes.
    root, _ = exported
    vsta = VSTADataset(base_dataset(root), speeds=[0.5, 1.5], seed=0)
    loader = torch.utils.data.DataLoader(vsta, batch_size=4, num_workers=2, shuffle=False)
    batch = next(iter(loader))
    assert batch["action"].shape == (4, 10, 7) and batch["observation.speed"].shape == (4, 1)
    expected = torch.stack([vsta[i]["action"] for i in range(4)])
    assert torch.equal(batch["action"], expected)  # seeded: the same items in a worker as in this process
