"""The camera encoders, their augmentation, and what a policy reads (exact checks, no simulator)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from tempovla.data.obs_names import inputs_text, policy_inputs  # noqa: E402
from tempovla.policy.config import ModelConfig  # noqa: E402
from tempovla.policy.vision import (  # noqa: E402
    ImageEncoder,
    SpatialSoftmax,
    area_downsample,
    random_shift,
)

pytestmark = pytest.mark.policy


def test_area_downsample_averages_square_blocks_exactly() -> None:
    x = torch.arange(2 * 3 * 8 * 8, dtype=torch.float32).reshape(2, 3, 8, 8)
    y = area_downsample(x, 4)
    expected = x.reshape(2, 3, 4, 2, 4, 2).mean(dim=(3, 5))
    assert y.shape == (2, 3, 4, 4) and torch.equal(y, expected)
    assert area_downsample(x, 8) is x and area_downsample(x, 0) is x


def test_area_downsample_refuses_a_size_that_does_not_divide() -> None:
    with pytest.raises(ValueError, match=r"a 8x8 camera image cannot be area-downsampled to 3x3"):
        area_downsample(torch.zeros(1, 3, 8, 8), 3)


def test_random_shift_is_a_crop_of_the_replicate_padded_image() -> None:
    x = torch.rand(5, 3, 10, 10)
    assert torch.equal(random_shift(x, 0), x)
    gen = torch.Generator().manual_seed(3)
    y = random_shift(x, 2, gen)
    padded = torch.nn.functional.pad(x, (2, 2, 2, 2), mode="replicate")
    offsets = torch.randint(0, 5, (5, 2), generator=torch.Generator().manual_seed(3)).tolist()
    for i, (dy, dx) in enumerate(offsets):
        assert torch.equal(y[i], padded[i, :, dy : dy + 10, dx : dx + 10])
    # a shift moves content by at most the pad: the centre pixel stays within 2 of where it was
    assert not torch.equal(y, x) or all(o == [2, 2] for o in offsets)


def test_spatial_softmax_finds_a_single_hot_spot() -> None:
    ssm = SpatialSoftmax(1, 1)
    with torch.no_grad():
        ssm.maps.weight.fill_(1.0)
        ssm.maps.bias.zero_()
        ssm.log_temperature.fill_(-4.0)  # a sharp softmax
    feats = torch.zeros(1, 1, 9, 9)
    feats[0, 0, 2, 6] = 1.0  # row 2 (y), column 6 (x)
    (x, y) = ssm(feats)[0, 0].tolist()
    grid = np.linspace(-1.0, 1.0, 9)
    assert x == pytest.approx(grid[6], abs=1e-3) and y == pytest.approx(grid[2], abs=1e-3)


@pytest.mark.parametrize(("kind", "tokens"), [("cnn", 16), ("resnet", 17)])
def test_encoders_give_tokens_of_the_model_width(kind: str, tokens: int) -> None:
    enc = ImageEncoder(32, kind, encoder_size=32, shift=2).eval()
    images = torch.randint(0, 256, (3, 64, 64, 3), dtype=torch.uint8)
    out = enc(images)
    assert out.shape == (3, tokens, 32)
    assert torch.equal(out, enc(images))  # no shift outside training


def test_the_shift_runs_in_training_only_and_follows_its_generator() -> None:
    enc = ImageEncoder(16, "resnet", encoder_size=32, shift=4).train()
    images = torch.randint(0, 256, (4, 64, 64, 3), dtype=torch.uint8)
    a = enc(images, generator=torch.Generator().manual_seed(0))
    b = enc(images, generator=torch.Generator().manual_seed(0))
    c = enc(images, generator=torch.Generator().manual_seed(1))
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_the_shift_follows_the_datasets_uniform_draws() -> None:
    x = torch.rand(3, 3, 6, 6)
    u = torch.tensor([[0.0, 0.0], [0.99, 0.99], [0.5, 0.1]])
    y = random_shift(x, 2, uniform=u)
    padded = torch.nn.functional.pad(x, (2, 2, 2, 2), mode="replicate")
    for i, (dy, dx) in enumerate([(0, 0), (4, 4), (2, 0)]):
        assert torch.equal(y[i], padded[i, :, dy : dy + 6, dx : dx + 6])


def test_an_unknown_encoder_is_one_line() -> None:
    with pytest.raises(ValueError, match=r"image encoder 'vit'"):
        ModelConfig(image_encoder="vit")
    with pytest.raises(ValueError, match=r"image_shift must be >= 0, got -1"):
        ModelConfig(image_shift=-1)


def test_a_resnet_policy_trains_and_samples_on_two_cameras_of_camera_size() -> None:
    from tempovla.policy.model import TempoPolicy

    cams = ("agentview_rgb", "eye_in_hand_rgb")
    cfg = ModelConfig(
        state_dim=9,
        d_model=32,
        num_heads=4,
        prefix_layers=1,
        expert_layers=1,
        mod_hidden=32,
        image_keys=cams,
        image_size=64,
        image_encoder="resnet",
        encoder_size=32,
        image_shift=2,
        speed_anchors=(0.5, 1.0, 1.5),
        conditioning="modulation",
    )
    model = TempoPolicy(cfg)
    model.normalizer.set_stats(
        {"state.mean": np.zeros(9), "state.std": np.ones(9), "action.mean": np.zeros(7), "action.std": np.ones(7)}
    )
    b = 4
    batch = {
        "state": torch.randn(b, 9),
        "actions": torch.randn(b, cfg.horizon, 7),
        "action_mask": torch.ones(b, cfg.horizon, dtype=torch.bool),
        "speed": torch.tensor([0.5, 1.0, 1.5, 1.0]),
        "instruction": ["pick the bowl"] * b,
        "noise": torch.randn(b, cfg.horizon, 7),
        "time": torch.rand(b),
        **{f"images/{c}": torch.randint(0, 256, (b, 64, 64, 3), dtype=torch.uint8) for c in cams},
        "shift": torch.rand(b, 2, 2),
    }
    loss = model.compute_loss(batch, generator=torch.Generator().manual_seed(0))
    assert loss.shape == (b,) and torch.isfinite(loss).all()
    loss.mean().backward()
    assert model.image_encoder.net.stem[0].weight.grad.abs().sum() > 0  # the cameras reach the loss
    model.eval()
    obs = {
        "state": np.zeros(9, np.float32),
        "instruction": "pick the bowl",
        **{f"images/{c}": np.zeros((64, 64, 3), np.uint8) for c in cams},
    }
    noise = torch.zeros(1, cfg.horizon, 7)
    a1 = model.sample_actions(obs, speed=1.0, noise=noise)
    a2 = model.sample_actions(obs, speed=1.0, noise=noise)
    assert a1.shape == (1, cfg.horizon, 7) and torch.equal(a1, a2)


def test_policy_inputs_mark_simulator_state_as_privileged() -> None:
    proprio = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
    seen = policy_inputs(("agentview_rgb", "eye_in_hand_rgb"), proprio)
    assert seen == {"cameras": ["agentview_rgb", "eye_in_hand_rgb"], "state_keys": list(proprio), "privileged": False}
    assert inputs_text(seen) == "2 cameras + proprio"
    # the flat simulator state (every object's pose) is the default under tempovla's naming
    flat = policy_inputs((), ())
    assert flat == {"cameras": [], "state_keys": ["state"], "privileged": True}
    assert inputs_text(flat) == "sim state (privileged)"
    assert policy_inputs((), ("robot0_eef_pos", "akita_black_bowl_1_pos"))["privileged"]
    assert policy_inputs(("observation.images.image",), (), "lerobot")["privileged"] is False
    assert policy_inputs((), (), "libero")["privileged"] is False  # ee_pos, ee_ori, gripper_states


def test_the_vision_preset_is_a_resnet_on_64_pixel_cameras() -> None:
    from tempovla.policy.config import preset

    cfg = ModelConfig(**preset("vision").model, state_dim=9, image_keys=("agentview_rgb",))
    assert (cfg.image_encoder, cfg.encoder_size, cfg.image_shift) == ("resnet", 64, 4)


def test_the_generator_stores_camera_frames_only_compressed() -> None:
    from tempovla.expert.generate import is_camera

    assert is_camera(np.zeros((5, 128, 128, 3), np.uint8))
    assert not is_camera(np.zeros((5, 128, 128, 3), np.float32)) and not is_camera(np.zeros((5, 9), np.uint8))


def test_training_refuses_a_camera_the_data_lacks_and_mixed_image_sizes(tmp_path, capsys) -> None:
    from tempovla.data.episodes import write_episodes
    from tempovla.policy.cli import train_main
    from tempovla.policy.synthetic import reach_episodes

    write_episodes(tmp_path / "d32.hdf5", reach_episodes(2, seed=0, image_size=32))
    common = ["--preset", "tiny", "--steps", "1", "--no-progress", "--out", str(tmp_path / "run")]
    assert train_main(["--data", str(tmp_path / "d32.hdf5"), "--image-keys", "wrist_rgb", *common]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: episode 'demo_0' has no obs/wrist_rgb; available keys: agentview_rgb, state"]
    write_episodes(tmp_path / "mixed" / "d16.hdf5", reach_episodes(2, seed=1, image_size=16))
    write_episodes(tmp_path / "mixed" / "d32.hdf5", reach_episodes(2, seed=0, image_size=32))
    assert train_main(["--data", str(tmp_path / "mixed"), "--image-keys", "agentview_rgb", *common]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "camera images must all be square and of one size" in line and "16x16" in line and "32x32" in line
    assert not (tmp_path / "run").exists()  # refused before a run folder was written
