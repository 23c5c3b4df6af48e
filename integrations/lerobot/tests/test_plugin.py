"""The plugin is found the way lerobot-train finds it, and its configs reject bad speed options in one line."""

import subprocess
import sys

import pytest
from lerobot_policy_tempo import PI05TempoConfig, SmolVLATempoConfig


def test_lerobot_discovers_the_plugin_by_its_distribution_name():
    # A fresh interpreter that never imports us: only LeRobot's own discovery can register the two types.
    code = (
        "from lerobot.configs import PreTrainedConfig\n"
        "assert 'smolvla_tempo' not in PreTrainedConfig.get_known_choices()\n"
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "register_third_party_plugins()\n"
        "from lerobot.policies.factory import get_policy_class\n"
        "print(get_policy_class('pi05_tempo').__name__, get_policy_class('smolvla_tempo').__name__)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.split() == ["PI05TempoPolicy", "SmolVLATempoPolicy"]


def test_the_factory_resolves_our_processors(smolvla_kwargs):
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot_policy_tempo.common import SpeedPromptStep

    pre, _ = make_pre_post_processors(SmolVLATempoConfig(**smolvla_kwargs), dataset_stats=None)
    assert any(isinstance(s, SpeedPromptStep) for s in pre.steps)


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"conditioning": "txt"}, "unknown conditioning 'txt' (did you mean 'text'?)"),
        ({"speeds": [0.5, -1]}, "-1"),
        ({"default_speed": 0}, "default_speed must be a positive finite number, got 0"),
        ({"text_template": "go fast. "}, "has no '{speed}' placeholder"),
        ({"out_of_range": "wrap"}, "unknown out_of_range policy 'wrap'"),
        ({"vsta_layout": "libro"}, "did you mean 'libero'?"),
        ({"vsta_mode": "fast"}, "unknown vsta_mode 'fast'"),
        ({"soft_prompt_tokens": 0}, "soft_prompt_tokens must be >= 1, got 0"),
    ],
)
def test_bad_speed_options_are_one_line_errors(kw, message):
    for cls in (PI05TempoConfig, SmolVLATempoConfig):
        with pytest.raises(ValueError) as info:
            cls(**kw)
        assert message in str(info.value) and "\n" not in str(info.value)


def test_speeds_are_canonicalized():
    cfg = PI05TempoConfig(speeds=[1.5, 0.5, 1.0])
    assert cfg.speeds == [0.5, 1.0, 1.5] and cfg.type == "pi05_tempo"
    # one speed parser in the whole project (tempovla.common.parse_speeds): a repeated speed is an error naming it
    with pytest.raises(ValueError, match=r"repeats 0\.5; give each speed once"):
        PI05TempoConfig(speeds=[1.5, 0.5, 1.0, 0.5])


def test_the_speed_step_gives_every_sample_a_speed():
    import torch
    from lerobot.processor import TransitionKey
    from lerobot_policy_tempo.common import SpeedPromptStep

    obs, data = TransitionKey.OBSERVATION, TransitionKey.COMPLEMENTARY_DATA
    step = SpeedPromptStep("text", default_speed=1.25)
    out = step({obs: {"observation.state": torch.zeros(3, 5)}, data: {"task": ["a", "b", "c"]}})
    assert out[obs]["observation.speed"].tolist() == [[1.25]] * 3
    assert out[data]["task"] == [f"Perform the task at 1.25x speed. {t}" for t in "abc"]
    out = step({obs: {"observation.speed": torch.tensor([[0.5], [2.0]])}, data: {"task": ["a", "b"]}})
    assert out[data]["task"] == ["Perform the task at 0.5x speed. a", "Perform the task at 2x speed. b"]
    no_task = SpeedPromptStep("modulation")({obs: {"observation.state": torch.zeros(3, 5)}, data: {}})
    assert no_task[obs]["observation.speed"].shape == (3, 1)
    with pytest.raises(ValueError, match=r"3 tasks but 2 speeds in observation\.speed"):
        step({obs: {"observation.speed": torch.tensor([[0.5], [2.0]])}, data: {"task": ["a", "b", "c"]}})
