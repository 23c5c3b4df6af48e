"""pi05_tempo against upstream pi0.5 on a tiny random PaliGemma (patched sizes, local tokenizer): identical at init
(modulation) and after loading an upstream checkpoint, a loss over valid steps only (upstream 0.6.1 averages over
padded steps too), the speed moves the actions."""

import pytest
import torch
from lerobot.policies.pi05.configuration_pi05 import PI05Config
from lerobot.policies.pi05.modeling_pi05 import PI05Policy
from lerobot_policy_tempo.common import speed_scope
from lerobot_policy_tempo.configuration_pi05_tempo import PI05TempoConfig
from lerobot_policy_tempo.modeling_pi05_tempo import PI05TempoPolicy
from lerobot_policy_tempo.processor_pi05_tempo import make_pi05_tempo_pre_post_processors

from conftest import batch_for


def upstream_config(kw):
    return PI05Config(**{k: v for k, v in kw.items() if k != "tokenizer_name"})


def build(kw, conditioning, seed=0, **extra):
    torch.manual_seed(seed)
    policy = PI05TempoPolicy(PI05TempoConfig(conditioning=conditioning, **kw, **extra))
    pre, _ = make_pi05_tempo_pre_post_processors(policy.config, None)
    return policy, pre


def noise(n=2, seed=1):
    return torch.randn(n, 10, 8, generator=torch.Generator().manual_seed(seed))


def raw_batch(**kw):
    b = batch_for(None, **kw)
    b["observation.state"] = b["observation.state"].clamp(-1, 1)  # pi0.5 discretizes the normalized state
    return b


def test_modulation_at_init_gives_upstream_outputs_and_loads_an_upstream_checkpoint(pi05_kwargs, tmp_path):
    torch.manual_seed(0)
    upstream = PI05Policy(upstream_config(pi05_kwargs))
    upstream.save_pretrained(tmp_path / "pi05")
    ours = PI05TempoPolicy.from_pretrained(
        tmp_path / "pi05", config=PI05TempoConfig(conditioning="modulation", **pi05_kwargs)
    )
    assert ours.model.speed_mod.fc2.weight.abs().sum() == 0  # absent from the checkpoint: kept at its zero init
    pre, _ = make_pi05_tempo_pre_post_processors(ours.config, None)
    b = pre(raw_batch())
    ref = upstream.predict_action_chunk(dict(b), noise=noise())
    for s in (0.5, 1.0, 1.5):
        assert torch.equal(ours.predict_action_chunk(dict(b), speed=s, noise=noise()), ref)


def test_from_pretrained_refuses_a_checkpoint_that_does_not_fit(pi05_kwargs, tmp_path):
    torch.manual_seed(0)
    other = PI05Policy(upstream_config({**pi05_kwargs, "max_action_dim": 16}))  # another action projection
    other.save_pretrained(tmp_path / "other")
    with pytest.raises(
        ValueError, match=r"checkpoint does not fit pi05_tempo \(size mismatch for model.action_in_proj"
    ):
        PI05TempoPolicy.from_pretrained(tmp_path / "other", config=PI05TempoConfig(**pi05_kwargs))
    with pytest.raises(ValueError, match=r"no model\.safetensors could be loaded"):
        PI05TempoPolicy.from_pretrained(tmp_path / "missing", config=PI05TempoConfig(**pi05_kwargs))


def test_the_loss_ignores_padded_steps_where_upstream_does_not(pi05_kwargs):
    ours, pre = build(pi05_kwargs, "text")
    upstream = PI05Policy(upstream_config(pi05_kwargs))
    upstream.load_state_dict(ours.state_dict())
    b = pre(raw_batch(pad_from=6))
    n, t = noise(), torch.tensor([0.3, 0.8])
    loss, info = ours.forward(dict(b), noise=n, time=t)
    images, img_masks = ours._preprocess_images(b)
    tokens, masks = b["observation.language.tokens"], b["observation.language.attention_mask"]
    with speed_scope(ours.model, torch.ones(2)):
        per_element = ours.model.forward(images, img_masks, tokens, masks, ours.prepare_action(b), n, t)[:, :, :7]
    torch.testing.assert_close(loss, per_element[:, :6].mean(), rtol=1e-6, atol=0)
    assert info["valid_fraction"] == pytest.approx(0.6)
    per_sample, _ = ours.forward(dict(b), reduction="none", noise=n, time=t)
    torch.testing.assert_close(per_sample, per_element[:, :6].mean(dim=(1, 2)), rtol=1e-6, atol=0)
    # Upstream 0.6.1 has no noise / time arguments: give it the same ones through its samplers.
    upstream.model.sample_noise = lambda shape, device: n
    upstream.model.sample_time = lambda bsize, device: t
    up_loss, _ = upstream.forward(dict(b))
    torch.testing.assert_close(up_loss, per_element.mean(), rtol=1e-6, atol=0)  # the padded steps count upstream
    assert not torch.isclose(up_loss, loss)
    # Without padding ours is upstream's loss.
    b_full = pre(raw_batch())
    torch.testing.assert_close(ours.forward(dict(b_full), noise=n, time=t)[0], upstream.forward(dict(b_full))[0])


def test_two_optimizer_steps_then_the_speed_changes_the_actions(pi05_kwargs):
    ours, pre = build(pi05_kwargs, "modulation")
    opt = torch.optim.AdamW(ours.parameters(), lr=1e-2)
    for step in range(2):
        loss, _ = ours.forward(pre(raw_batch(seed=step, speed=[0.5, 1.5][step], pad_from=8)))
        opt.zero_grad()
        loss.backward()
        opt.step()
        assert torch.isfinite(loss)
    b = pre(raw_batch())
    slow = ours.predict_action_chunk(dict(b), speed=0.5, noise=noise())
    fast = ours.predict_action_chunk(dict(b), speed=1.5, noise=noise())
    assert not torch.allclose(slow, fast)


@pytest.mark.parametrize("conditioning", ["text", "soft_prompt"])
def test_the_speed_changes_the_actions_at_init(pi05_kwargs, conditioning):
    ours, pre = build(pi05_kwargs, conditioning)
    if conditioning == "text":
        slow = ours.predict_action_chunk(pre(raw_batch(speed=0.5)), noise=noise())
        fast = ours.predict_action_chunk(pre(raw_batch(speed=1.5)), noise=noise())
        assert "Perform the task at 1.5x speed. pick up the butter" in pre(raw_batch(speed=1.5))["task"][1]
    else:
        b = pre(raw_batch())
        slow = ours.predict_action_chunk(dict(b), speed=0.5, noise=noise())
        fast = ours.predict_action_chunk(dict(b), speed=1.5, noise=noise())
    assert not torch.allclose(slow, fast)
    ours.reset()
    assert ours.select_action(pre(raw_batch(speed=0.5))).shape == (2, 7)
