"""The policy-input convention, written once (tempovla.policy.transforms) and used by the dataset, the chunk
policies of an evaluation and the server: exact checks of what each builds."""

import numpy as np
import pytest

from tempovla.policy.transforms import (
    CameraImages,
    Compose,
    PolicyInputs,
    WithInstruction,
    camera_images,
    image_key,
    observation_inputs,
    stack_inputs,
)

STATE = np.arange(4, dtype=np.float32)
IMG = np.full((2, 2, 3), 7, dtype=np.uint8)


def test_a_simulator_observation_becomes_the_policy_input_and_is_left_unchanged():
    obs = {"state": STATE, "agentview_rgb": IMG, "wrist_rgb": IMG + 1, "robot0_eef_pos": np.zeros(3)}
    before = dict(obs)
    inputs = observation_inputs(("agentview_rgb",), "pick it")(obs)
    assert set(inputs) == {"state", "instruction", "images/agentview_rgb"}
    assert inputs["state"] is STATE and inputs["images/agentview_rgb"] is IMG and inputs["instruction"] == "pick it"
    assert obs.keys() == before.keys() and all(obs[k] is before[k] for k in obs)
    # the same pipeline spelled out: the transforms compose in order
    spelled = Compose((CameraImages(("agentview_rgb",)), WithInstruction("pick it"), PolicyInputs()))(obs)
    assert spelled.keys() == inputs.keys() and image_key("agentview_rgb") == "images/agentview_rgb"


def test_a_missing_camera_is_an_error_naming_it():
    with pytest.raises(ValueError, match="the observation has no camera 'wrist_rgb'"):
        observation_inputs(("wrist_rgb",), "x")({"state": STATE})
    with pytest.raises(ValueError, match="the policy input has no 'images/wrist_rgb'"):
        camera_images({"state": STATE}, ("wrist_rgb",))
    assert camera_images({"state": STATE}, ("wrist_rgb",), strict=False) == {}


def test_inputs_stack_into_a_batch_and_mixed_cameras_are_refused():
    one = observation_inputs(("cam",), "a")({"state": STATE, "cam": IMG})
    two = observation_inputs(("cam",), "b")({"state": STATE + 1, "cam": IMG + 1})
    batch = stack_inputs([one, two])
    assert (
        batch["instruction"] == ["a", "b"]
        and batch["state"].shape == (2, 4)
        and batch["images/cam"].shape
        == (
            2,
            2,
            2,
            3,
        )
    )
    np.testing.assert_array_equal(batch["state"][1], STATE + 1)
    with pytest.raises(ValueError, match="differ in key 'images/cam'"):
        stack_inputs([one, {"state": STATE, "instruction": "c"}])


def test_the_chunk_policy_hands_the_model_exactly_the_convention():
    torch = pytest.importorskip("torch")
    from types import SimpleNamespace

    from tempovla.policy.adapter import TorchChunkPolicy

    seen = {}

    class Model:
        config = SimpleNamespace(image_keys=("cam",), horizon=3, action_dim=2)

        def sample_actions(self, obs, *, speed, num_steps, noise, out_of_range):
            seen.update(obs=obs, speed=speed, noise=noise)
            return torch.zeros(1, 3, 2)

    policy = TorchChunkPolicy(Model(), seed=3)
    chunk = policy({"state": STATE, "cam": IMG, "robot0_eef_pos": np.zeros(3)}, "go", 1.5)
    assert chunk.shape == (3, 2) and seen["speed"] == 1.5
    assert set(seen["obs"]) == {"state", "instruction", "images/cam"} and seen["obs"]["images/cam"] is IMG
    torch.testing.assert_close(seen["noise"], torch.randn(1, 3, 2, generator=torch.Generator().manual_seed(3)))


def test_a_training_sample_carries_the_same_convention():
    pytest.importorskip("torch")
    from tempovla.policy.dataset import VSTADataset, prepare_demos
    from tempovla.policy.synthetic import reach_episodes
    from tempovla.retime import ActionLayout

    layout = ActionLayout.preset("libero")
    demos = prepare_demos(reach_episodes(2, seed=1, image_size=8), layout, image_keys=("agentview_rgb",))
    item = VSTADataset(demos, (1.0, 1.5), layout, 4, seed=0)[5]
    frame = demos[int(item["demo"])].inputs(int(item["source"]))
    assert {"state", "instruction", "images/agentview_rgb"} <= set(item)
    assert item["instruction"] == frame["instruction"] == demos[int(item["demo"])].instruction
    for key in ("state", "images/agentview_rgb"):
        np.testing.assert_array_equal(item[key], frame[key])
