"""Flow matching as stateless functions: analytic checks of the time convention and the integrator."""

import pytest

torch = pytest.importorskip("torch")

from tempovla.policy import flow  # noqa: E402

pytestmark = pytest.mark.policy


def test_interpolation_endpoints_follow_the_convention():
    noise, actions = torch.randn(2, 10, 7), torch.randn(2, 10, 7)
    assert torch.equal(flow.interpolate(noise, actions, torch.zeros(2)), noise)  # t = 0 is noise
    assert torch.allclose(flow.interpolate(noise, actions, torch.ones(2)), actions, atol=1e-6)  # t = 1 is the data
    t = torch.tensor([0.25, 0.75])
    x = flow.interpolate(noise, actions, t)
    assert torch.allclose(x[1], 0.25 * noise[1] + 0.75 * actions[1], atol=1e-6)  # float32 round-off near zero


def test_the_target_velocity_carries_noise_to_the_data_in_one_euler_step():
    # float64: in float32, noise + (actions - noise) can miss an action near zero by one rounding (~1e-7), which
    # allclose's default atol of 1e-8 then reports as a failure for some random draws.
    gen = torch.Generator().manual_seed(0)
    noise = torch.randn(3, 10, 7, generator=gen, dtype=torch.float64)
    actions = torch.randn(3, 10, 7, generator=gen, dtype=torch.float64)
    u = flow.target_velocity(noise, actions)
    assert torch.allclose(flow.euler_integrate(lambda x, t: u, noise, 1), actions, rtol=0, atol=1e-12)


@pytest.mark.parametrize("steps", [1, 3, 10])
def test_a_constant_velocity_field_integrates_exactly(steps):
    x0 = torch.randn(2, 10, 7, dtype=torch.float64)
    v = torch.randn(2, 10, 7, dtype=torch.float64)
    out = flow.euler_integrate(lambda x, t: v, x0, steps)
    assert torch.allclose(out, x0 + v, atol=1e-12)


def test_euler_visits_the_left_end_of_each_step():
    seen = []
    flow.euler_integrate(lambda x, t: seen.append(t[0].item()) or torch.zeros_like(x), torch.zeros(1, 2, 2), 4)
    assert seen == [0.0, 0.25, 0.5, 0.75]
    with pytest.raises(ValueError, match="num_steps"):
        flow.euler_integrate(lambda x, t: x, torch.zeros(1, 1, 1), 0)


@pytest.mark.parametrize("dist", ["beta", "uniform"])
def test_sample_time_range_and_reproducibility(dist):
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    t = flow.sample_time(20_000, dist, generator=g1)
    assert torch.equal(t, flow.sample_time(20_000, dist, generator=g2))
    assert t.min() >= 0 and t.max() <= 1 - flow.T_EPS
    # 1 - Beta(1.5, 1) has mean 0.4 (weight on the noisy end); uniform has mean 0.5.
    assert abs(t.mean().item() - (0.4 if dist == "beta" else 0.5) * (1 - flow.T_EPS)) < 0.01
    with pytest.raises(ValueError, match="unknown time distribution"):
        flow.sample_time(2, "gauss")


def test_masked_mse_ignores_padding():
    pred, target = torch.zeros(2, 4, 3), torch.ones(2, 4, 3)
    mask = torch.tensor([[1, 1, 0, 0], [1, 1, 1, 1]], dtype=torch.bool)
    target[0, 2:] = 1e6  # padded garbage must not matter
    assert torch.allclose(flow.masked_mse(pred, target, mask), torch.ones(2))
