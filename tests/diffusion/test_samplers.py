import pytest
import torch

from cdmp.diffusion import DDIMScheduler, DDPMScheduler, cosine_schedule, sample


@pytest.mark.parametrize("cls", [DDPMScheduler, DDIMScheduler])
def test_add_noise_then_exact_epsilon_gives_back_x0(cls):
    # float64: at t = 99 the inversion divides by sqrt(alpha_bar) ~ 0.02, which turns float32
    # rounding into ~1e-4 (the test failed now and then on unseeded float32 draws)
    s = cls(100, prediction="epsilon", clip=None)
    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(4, 9, 2, generator=g, dtype=torch.float64)
    eps = torch.randn(4, 9, 2, generator=g, dtype=torch.float64)
    t = torch.tensor([0, 10, 50, 99])
    xt = s.add_noise(x0, eps, t)
    for i in range(4):
        torch.testing.assert_close(
            s.predict_x0(eps[i : i + 1], xt[i : i + 1], int(t[i])),
            x0[i : i + 1],
            atol=1e-5,
            rtol=1e-5,
        )


def test_cosine_schedule_is_decreasing():
    ab = cosine_schedule(100)
    assert ab.shape == (100,) and torch.all(ab[1:] < ab[:-1]) and 0 < ab[-1] < 0.01 < ab[0] <= 1


def _oracle(x0):
    return lambda x, t: x0.expand_as(x)


def test_ddim_eta0_is_deterministic_for_a_seed_and_exact_with_an_oracle():
    x0 = torch.randn(1, 9, 2).clamp(-1, 1)
    s = DDIMScheduler(100, eta=0.0)
    s.set_timesteps(10)
    a = sample(_oracle(x0), s, (3, 9, 2), torch.Generator().manual_seed(1))
    b = sample(_oracle(x0), s, (3, 9, 2), torch.Generator().manual_seed(1))
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    torch.testing.assert_close(a, x0.expand(3, -1, -1), atol=1e-4, rtol=1e-4)


def test_ddpm_with_an_oracle_reaches_x0_and_inpaints():
    x0 = torch.randn(1, 9, 2).clamp(-1, 1)
    s = DDPMScheduler(100)
    s.set_timesteps(20)
    mask = torch.zeros(2, 9, 2, dtype=torch.bool)
    mask[:, 0] = True
    values = torch.zeros(2, 9, 2)
    values[:, 0] = 0.5
    out = sample(_oracle(x0), s, (2, 9, 2), torch.Generator().manual_seed(0), mask, values)
    assert torch.all(out[:, 0] == 0.5)
    torch.testing.assert_close(out[:, 1:], x0.expand(2, -1, -1)[:, 1:], atol=1e-4, rtol=1e-4)


def test_set_timesteps():
    s = DDIMScheduler(100)
    s.set_timesteps(5)
    assert s.timesteps.tolist() == [99, 74, 50, 25, 0]
    assert s.prev_timestep(0) == -1
    with pytest.raises(ValueError):
        DDIMScheduler(100, prediction="velocity")
