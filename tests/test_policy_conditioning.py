"""The three speed-conditioning schemes: shapes, zero-init identity, nearest anchor, out-of-range, gradients."""

import logging

import pytest

torch = pytest.importorskip("torch")

from tempovla.policy.conditioning import (  # noqa: E402
    SoftPromptBank,
    SpeedModulation,
    TextPrefix,
    format_speed,
    sinusoidal_embedding,
)

pytestmark = pytest.mark.policy


def test_the_prompt_spelling_is_the_one_helper():
    # the spelling rule itself is tested with the helper, tests/test_common.py
    from tempovla import common, policy

    assert format_speed is common.format_speed and policy.format_speed is common.format_speed


def test_text_prefix_is_the_papers_phrase():
    assert TextPrefix()("pick up the ketchup", 1.25) == "Perform the task at 1.25x speed. pick up the ketchup"
    assert TextPrefix()("x", 1.0) == "Perform the task at 1x speed. x"
    with pytest.raises(ValueError, match="placeholder"):
        TextPrefix("no speed here")


def test_speed_modulation_shapes_and_zero_init_identity():
    mod = SpeedModulation(dim=16, hidden=8)
    s = torch.tensor([0.5, 1.0, 1.5, 2.0])
    out = mod(s)
    assert out.shape == (4, 16)
    assert torch.equal(out, torch.zeros(4, 16))  # last layer zero: a pretrained model is unchanged at init
    emb = torch.randn(4, 16)
    assert torch.equal(mod.condition(emb, s), emb)
    assert mod.condition(emb, 1.25).shape == (4, 16)  # a scalar speed broadcasts over the batch


def test_speed_modulation_uses_log_speed_so_half_and_double_are_symmetric():
    mod = SpeedModulation(dim=4, hidden=8)
    with torch.no_grad():
        mod.fc1.bias.zero_()
        mod.fc2.weight.normal_()
        mod.fc2.bias.zero_()
        # silu(x) - silu(-x) = x, so with zero biases phi(2) - phi(1) = -(phi(0.5) - phi(1)) only through log s.
        h_up = mod.fc1(torch.log(torch.tensor([[2.0]])))
    assert torch.allclose(h_up, -mod.fc1(torch.log(torch.tensor([[0.5]]))))
    assert torch.equal(mod(1.0), torch.zeros(1, 4))  # log 1 = 0 and zero biases: 1x is the origin


def test_speed_modulation_gradients_reach_the_last_layer_at_init_and_then_all():
    mod = SpeedModulation(dim=8, hidden=8)
    opt = torch.optim.SGD(mod.parameters(), lr=0.1)
    target = torch.randn(3, 8)
    for step in range(2):
        opt.zero_grad()
        loss = ((mod(torch.tensor([0.5, 1.5, 2.0])) - target) ** 2).sum()
        loss.backward()
        assert mod.fc2.weight.grad.abs().sum() > 0
        if step == 1:  # the first layer is reached once the zero last layer has moved
            assert mod.fc1.weight.grad.abs().sum() > 0
        opt.step()


def test_soft_prompt_bank_shapes_and_nearest_anchor():
    bank = SoftPromptBank([1.5, 0.75, 1.0, 1.25], num_tokens=8, dim=16)
    assert bank.tokens.shape == (4, 8, 16)
    assert bank.anchors.tolist() == [0.75, 1.0, 1.25, 1.5]  # sorted
    idx = bank.index(torch.tensor([0.75, 0.8, 0.9, 1.1, 1.2, 1.3, 1.5]))
    assert idx.tolist() == [0, 0, 1, 1, 2, 2, 3]
    assert bank.index(0.875).tolist() == [0]  # an exact tie goes to the slower anchor
    out = bank(torch.tensor([1.0, 1.49]))
    assert out.shape == (2, 8, 16)
    assert torch.equal(out[0], bank.tokens[1]) and torch.equal(out[1], bank.tokens[3])


def test_soft_prompt_out_of_range_errors_or_clamps_with_a_log(caplog):
    strict = SoftPromptBank([0.75, 1.5], num_tokens=2, dim=4)
    with pytest.raises(ValueError, match=r"speed 2 is outside .*\[0.75, 1.5\]"):
        strict.index(2.0)
    with pytest.raises(ValueError, match="outside"):
        strict.index(0.5)
    assert strict.index(1.5 * (1 + 1e-9)).tolist() == [1]  # round-off at an end is not "outside"
    clamp = SoftPromptBank([0.75, 1.5], num_tokens=2, dim=4, out_of_range="clamp")
    with caplog.at_level(logging.WARNING, logger="tempovla.policy.conditioning"):
        assert clamp.index(torch.tensor([3.0, 0.1])).tolist() == [1, 0]
    assert "clamped" in caplog.text
    with pytest.raises(ValueError, match="did you mean 'clamp'"):
        SoftPromptBank([1.0], out_of_range="clmap")


def test_soft_prompt_insert_goes_between_images_and_language_and_gets_gradients():
    bank = SoftPromptBank([0.5, 1.0, 1.5], num_tokens=3, dim=4)
    prefix = torch.randn(2, 5, 4)
    mask = torch.tensor([[1, 1, 1, 1, 0], [1, 1, 1, 0, 0]], dtype=torch.bool)
    tokens, new_mask = bank.insert(prefix, mask, 2, torch.tensor([0.5, 1.5]))
    assert tokens.shape == (2, 8, 4) and new_mask.shape == (2, 8)
    assert torch.equal(tokens[:, :2], prefix[:, :2]) and torch.equal(tokens[:, 5:], prefix[:, 2:])
    assert torch.equal(tokens[0, 2:5], bank.tokens[0]) and torch.equal(tokens[1, 2:5], bank.tokens[2])
    assert new_mask[:, 2:5].all() and torch.equal(new_mask[:, 5:], mask[:, 2:])
    tokens.sum().backward()
    grad = bank.tokens.grad
    assert grad[0].abs().sum() > 0 and grad[2].abs().sum() > 0 and grad[1].abs().sum() == 0  # only used anchors


def test_sinusoidal_embedding_shape_and_range():
    e = sinusoidal_embedding(torch.tensor([0.0, 0.5, 1.0]), 16)
    assert e.shape == (3, 16) and e.abs().max() <= 1.0
    assert not torch.allclose(e[0], e[2])
