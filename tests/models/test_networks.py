import pytest
import torch

from cdmp.cascade.model import CascadeConfig
from cdmp.models import Denoiser, DenoiserConfig, PointNet2Encoder, TemporalUnet
from cdmp.models.encoders import ball_query, farthest_point_sample


@pytest.mark.parametrize("steps", [(1, 8), (1, 4, 16)])
def test_every_level_horizon_with_and_without_reference(steps):
    cfg = CascadeConfig(steps=steps, dims=(16, 32, 64), obs_dim=32)
    for k in range(1, cfg.levels + 1):
        dc = cfg.denoiser_config(k)
        m = Denoiser(dc)
        b, h = 3, cfg.horizon(k)
        x = torch.randn(b, h, 2)
        feat = m.encode_obs(torch.rand(b, 64, 64))
        ref = torch.randn(b, h, 2) if dc.ref_dim else None
        out = m(x, torch.randint(0, 100, (b,)), feat, torch.randn(b, 4), ref)
        assert out.shape == (b, h, 2)
        assert (dc.ref_dim == 0) == (k == cfg.levels)


@pytest.mark.parametrize("h", [2, 5, 9, 17, 33, 65])
def test_unet_any_horizon(h):
    net = TemporalUnet(7, 7, 16, dims=(8, 16, 32))
    assert net(torch.randn(2, h, 7), torch.randn(2, 16), torch.randn(2, h, 7)).shape == (2, h, 7)
    with pytest.raises(ValueError):
        net(torch.randn(2, h, 7), torch.randn(2, 16))


def test_pointnet2_shapes_and_point_order_invariance():
    torch.manual_seed(0)
    enc = PointNet2Encoder(dim=3, feat_dim=1, out_dim=32, centers=(32, 8), k=8, width=16).eval()
    pts = torch.rand(2, 200, 3)
    lab = torch.randint(0, 2, (2, 200, 1)).float()
    out = enc(pts, lab)
    assert out.shape == (2, 32)
    # farthest-point sampling starts at index 0, so keep point 0 in place when permuting
    perm = torch.cat([torch.zeros(1, dtype=torch.long), 1 + torch.randperm(199)])
    torch.testing.assert_close(enc(pts[:, perm], lab[:, perm]), out, atol=1e-5, rtol=1e-4)


def test_fps_and_ball_query():
    xyz = torch.tensor([[[0.0, 0], [0.01, 0], [1, 0], [0, 1], [1, 1]]])
    idx = farthest_point_sample(xyz, 3)
    assert idx[0, 0] == 0 and set(idx[0].tolist()) <= {0, 2, 3, 4} and idx[0, 1] == 4
    nb = ball_query(xyz, xyz[:, :1], 0.05, 3)
    assert set(nb[0, 0].tolist()) <= {0, 1}


def test_denoiser_config_validation():
    with pytest.raises(ValueError):
        DenoiserConfig(obs="radar")


def test_the_fps_kernel_picks_the_reference_points():
    """Farthest-point sampling on the CPU (one numba kernel) picks the indices the tensor
    reference picks, in order, in float32 and float64, from index 0 and from a random first
    point, and on clouds with repeated points (ties go to the first)."""
    from cdmp.models.encoders import _fps_torch

    g = torch.Generator().manual_seed(3)
    for dtype in (torch.float32, torch.float64):
        for n, m, c in ((6144, 256, 3), (256, 64, 3), (500, 40, 2)):
            xyz = torch.rand(2, n, c, generator=g, dtype=dtype)
            xyz[:, n // 2 :] = xyz[:, : n - n // 2]  # every point twice
            for gen in (None, torch.Generator().manual_seed(5)):
                got = farthest_point_sample(xyz, m, gen)
                again = torch.Generator().manual_seed(5)
                far = (torch.zeros(2, dtype=torch.long) if gen is None
                       else torch.randint(0, n, (2,), generator=again))  # fmt: skip
                want = _fps_torch(xyz, m, far)
                torch.testing.assert_close(got, want, rtol=0, atol=0)
