"""The inference-only U-Net (cdmp.models.fast) against the module it is made from."""

import pytest
import torch
import torch.nn.functional as F

from cdmp.models import Denoiser, DenoiserConfig, TemporalUnet
from cdmp.models.fast import FastUnet, fast_unet, mish


def test_mish_is_torchs_mish_over_its_whole_range():
    x = torch.cat([torch.linspace(-60, 60, 20001), torch.tensor([0.0, -1e-8, 1e-8])])
    torch.testing.assert_close(mish(x.clone()), F.mish(x), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("h", [2, 9, 17, 65])
@pytest.mark.parametrize("rows", ["one", "groups", "all"])
def test_fast_unet_equals_the_module(h, rows):
    """Any horizon, with and without reference channels; conditioning shared by every row,
    by consecutive groups (candidates of several problems) or distinct."""
    g = torch.Generator().manual_seed(h)
    for ref_dim in (0, 3):
        net = TemporalUnet(3, ref_dim, 24, dims=(8, 16, 32)).eval()
        for p in net.parameters():  # not the initial weights: nonzero biases, scales
            p.data.normal_(0, 0.3, generator=g)
        b = 6
        cond = torch.randn(b, 24, generator=g)
        if rows == "one":
            cond = cond[:1].expand(b, 24).contiguous()
        elif rows == "groups":
            cond = cond[[0, 0, 0, 3, 3, 5]]
        x = torch.randn(b, h, 3, generator=g)
        ref = torch.randn(b, h, ref_dim, generator=g) if ref_dim else None
        with torch.no_grad():
            want = net(x, cond, ref)
        torch.testing.assert_close(FastUnet(net)(x, cond, ref), want, rtol=1e-4, atol=1e-5)


def test_the_denoiser_samples_through_it_and_trains_through_the_module():
    torch.manual_seed(0)
    d = Denoiser(DenoiserConfig(dims=(8, 16, 32), obs_dim=16, cfg_dim=8, time_dim=8)).eval()
    x, t, q = torch.randn(4, 9, 2), torch.randint(0, 100, (4,)), torch.randn(4, 4)
    feat = torch.randn(4, 16)
    with torch.no_grad():
        fast = d(x, t, feat, q)
    assert "_fast" in d.unet.__dict__
    slow = d(x, t, feat, q)  # gradients on: the module itself
    assert slow.requires_grad
    torch.testing.assert_close(fast, slow.detach(), rtol=1e-4, atol=1e-5)
    # a step of training changes the weights: the packed copy is rebuilt, not reused
    opt = torch.optim.SGD(d.parameters(), lr=0.5)
    d.train()
    d(x, t, feat, q).square().mean().backward()
    opt.step()
    d.eval()
    with torch.no_grad():
        again = d(x, t, feat, q)
    assert fast_unet(d.unet) is d.unet.__dict__["_fast"]
    torch.testing.assert_close(again, d.unet(x, torch.cat(
        [feat, d.cfg_encoder(q), d.time(t)], -1)).detach(), rtol=1e-4, atol=1e-5)  # fmt: skip
    assert not torch.allclose(again, fast)


@pytest.mark.parametrize("n", [1, 2, 5, 8, 9])
def test_the_resampling_layers_equal_torchs(n):
    """The U-Net's stride-2 convolution and its transposed convolution, as matrix products."""
    from torch import nn

    from cdmp.models.fast import _Conv, _Up

    g = torch.Generator().manual_seed(n)
    down, up = nn.Conv1d(5, 5, 3, stride=2, padding=1), nn.ConvTranspose1d(5, 5, 4, 2, 1)
    for p in (*down.parameters(), *up.parameters()):
        p.data.normal_(0, 0.5, generator=g)
    x = torch.randn(3, 5, n, generator=g)
    with torch.no_grad():
        torch.testing.assert_close(_Conv(down)(x), down(x), rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(_Up(up)(x), up(x), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="kernel 4"):
        _Up(nn.ConvTranspose1d(5, 5, 3, 2, 1))
