"""smolvla_tempo against upstream SmolVLA on a tiny random backbone: identical at init (modulation), the speed moves
the actions (all three schemes), the prompt carries the speed (text), padded steps are out of the loss."""

import pytest
import torch
from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig
from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy
from lerobot_policy_tempo.common import speed_scope
from lerobot_policy_tempo.configuration_smolvla_tempo import SmolVLATempoConfig
from lerobot_policy_tempo.modeling_smolvla_tempo import SmolVLATempoPolicy
from lerobot_policy_tempo.processor_smolvla_tempo import make_smolvla_tempo_pre_post_processors

from conftest import batch_for


def build(kw, conditioning, seed=0, **extra):
    torch.manual_seed(seed)
    policy = SmolVLATempoPolicy(SmolVLATempoConfig(conditioning=conditioning, **kw, **extra))
    pre, _ = make_smolvla_tempo_pre_post_processors(policy.config, None)
    return policy, pre


def noise(n=2, seed=1):
    return torch.randn(n, 10, 8, generator=torch.Generator().manual_seed(seed))


def test_modulation_at_init_gives_upstream_outputs_at_every_speed(smolvla_kwargs):
    torch.manual_seed(0)
    upstream = SmolVLAPolicy(SmolVLAConfig(**smolvla_kwargs))
    ours, pre = build(smolvla_kwargs, "modulation", seed=1)
    missing, unexpected = ours.load_state_dict(upstream.state_dict(), strict=False)  # an upstream checkpoint
    assert missing and all(k.startswith("model.speed_mod.") for k in missing) and not unexpected
    b = pre(batch_for(None))
    ref = upstream.predict_action_chunk(dict(b), noise=noise())
    time = torch.tensor([0.3, 0.8])
    ref_loss, _ = upstream.forward(dict(b), noise=noise(), time=time)
    for s in (0.5, 1.0, 1.5):
        assert torch.equal(ours.predict_action_chunk(dict(b), noise=noise(), speed=s), ref)
        loss, _ = ours.forward({**b, "observation.speed": torch.full((2, 1), s)}, noise=noise(), time=time)
        assert torch.equal(loss, ref_loss)


def test_two_optimizer_steps_move_phi_mod_and_then_the_speed_changes_the_actions(smolvla_kwargs):
    ours, pre = build(smolvla_kwargs, "modulation")
    opt = torch.optim.AdamW(ours.parameters(), lr=1e-2)
    for step in range(2):
        b = pre(batch_for(None, seed=step, speed=[0.5, 1.5][step]))
        loss, _ = ours.forward(b)
        opt.zero_grad()
        loss.backward()
        opt.step()
        assert torch.isfinite(loss)
    assert ours.model.speed_mod.fc2.weight.abs().sum() > 0
    b = pre(batch_for(None))
    slow = ours.predict_action_chunk(dict(b), noise=noise(), speed=0.5)
    fast = ours.predict_action_chunk(dict(b), noise=noise(), speed=1.5)
    assert not torch.allclose(slow, fast)


def test_text_prefix_puts_the_speed_in_the_prompt_and_changes_the_actions(smolvla_kwargs):
    ours, pre = build(smolvla_kwargs, "text")
    b_slow, b_fast = pre(batch_for(None, speed=0.75)), pre(batch_for(None, speed=1.25))
    assert b_slow["task"][0] == "Perform the task at 0.75x speed. pick up the milk and place it in the basket\n"
    assert not torch.equal(b_slow["observation.language.tokens"], b_fast["observation.language.tokens"])
    slow = ours.predict_action_chunk(dict(b_slow), noise=noise())
    fast = ours.predict_action_chunk(dict(b_fast), noise=noise())
    assert not torch.allclose(slow, fast)
    # The prompt was tokenized at 0.75: asking for another speed here would be silently ignored, so it is refused.
    with pytest.raises(ValueError, match=r"text conditioning: speed=\[1.5, 1.5\] but the prompt was tokenized at"):
        ours.select_action(dict(b_slow), speed=1.5)
    assert ours.select_action(dict(b_slow), speed=0.75).shape == (2, 7)


def test_soft_prompt_uses_the_nearest_anchor(smolvla_kwargs):
    ours, pre = build(smolvla_kwargs, "soft_prompt", speeds=[0.5, 1.0, 1.5])
    b = pre(batch_for(None))
    out = {s: ours.predict_action_chunk(dict(b), noise=noise(), speed=s) for s in (0.5, 1.0, 1.1, 1.5)}
    assert not torch.allclose(out[0.5], out[1.5]) and not torch.allclose(out[0.5], out[1.0])
    assert torch.equal(out[1.0], out[1.1])  # 1.1 -> anchor 1.0
    with pytest.raises(ValueError, match=r"speed 3 is outside the soft-prompt anchors' range \[0.5, 1.5\]"):
        ours.predict_action_chunk(dict(b), noise=noise(), speed=3.0)


def test_speed_is_per_chunk_in_select_action(smolvla_kwargs):
    ours, pre = build(smolvla_kwargs, "soft_prompt", speeds=[0.5, 1.5])
    b = pre(batch_for(None))
    ours.reset()
    first = ours.select_action(dict(b), noise=noise(), speed=0.5)
    rest = [ours.select_action(dict(b), noise=noise(), speed=1.5) for _ in range(9)]  # same chunk: queued at 0.5
    chunk = ours.predict_action_chunk(dict(b), noise=noise(), speed=0.5)
    assert torch.equal(torch.stack([first, *rest], dim=1), chunk)
    nxt = ours.select_action(dict(b), noise=noise(), speed=1.5)  # a new chunk, at the new speed
    assert torch.equal(nxt, ours.predict_action_chunk(dict(b), noise=noise(), speed=1.5)[:, 0])


def test_the_loss_ignores_padded_steps(smolvla_kwargs):
    ours, pre = build(smolvla_kwargs, "modulation")
    b = pre(batch_for(None, pad_from=6, speed=1.0))
    time = torch.tensor([0.3, 0.8])
    loss, _ = ours.forward(dict(b), noise=noise(), time=time)
    images, img_masks = ours.prepare_images(b)
    with speed_scope(ours.model, torch.ones(2)):
        per_element = ours.model.forward(
            images,
            img_masks,
            b["observation.language.tokens"],
            b["observation.language.attention_mask"],
            ours.prepare_state(b),
            ours.prepare_action(b),
            noise(),
            time,
        )[:, :, :7]
    torch.testing.assert_close(loss, per_element[:, :6].mean(), rtol=1e-6, atol=0)
    assert not torch.isclose(loss, per_element.mean())


def test_a_speed_must_be_a_positive_number(smolvla_kwargs):
    ours, pre = build(smolvla_kwargs, "modulation")
    b = pre(batch_for(None))
    with pytest.raises(ValueError, match=r"speed must be a finite number > 0, got -1\.0"):
        ours.predict_action_chunk(dict(b), speed=-1.0)
    with pytest.raises(ValueError, match=r"observation\.speed must be a finite number > 0"):
        pre(batch_for(None, speed=0.0))
