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


def _slow_read(fmap: torch.Tensor, x: float, y: float) -> torch.Tensor:
    """The local map ``(C, s, s)`` read bilinearly at frame point ``(x, y)`` ([-1, 1]², y up;
    row 0 the top, pixel centres at ``-1 + (i + 0.5) 2 / s``; past the edge: the edge)."""
    s = fmap.shape[-1]
    col = min(max((x + 1) * s / 2 - 0.5, 0.0), s - 1.0)
    row = min(max((1 - y) * s / 2 - 0.5, 0.0), s - 1.0)
    c0, r0 = int(col), int(row)
    c1, r1 = min(c0 + 1, s - 1), min(r0 + 1, s - 1)
    fc, fr = col - c0, row - r0
    top = fmap[:, r0, c0] * (1 - fc) + fmap[:, r0, c1] * fc
    bottom = fmap[:, r1, c0] * (1 - fc) + fmap[:, r1, c1] * fc
    return top * (1 - fr) + bottom * fr


@pytest.mark.parametrize("with_ref", [False, True])
def test_local_features_read_the_map_where_each_state_is(with_ref):
    """The denoiser's local channels are the encoder's map read at each state (and reference
    state), as a hand-written bilinear read gives them, in the image's orientation."""
    torch.manual_seed(0)
    cfg = DenoiserConfig(horizon=5, ref_dim=2 if with_ref else 0, local=3, obs_dim=16,
                         dims=(8, 16))  # fmt: skip
    m = Denoiser(cfg)
    b = 2
    feat = m.encode_obs(torch.rand(b, 64, 64))
    assert feat.shape == (b, 16 + 3 * 16 * 16)
    x = torch.rand(b, 5, 2) * 2.4 - 1.2  # some past the frame
    ref = torch.rand(b, 5, 2) * 2 - 1 if with_ref else None
    vec, chans = m._read_local(x, feat, ref)
    assert vec.shape == (b, 16) and chans.shape == (b, 5, (2 + 6) if with_ref else 3)
    _, fmap = m.obs_encoder.split(feat)
    for i in range(b):
        for j in range(5):
            want = _slow_read(fmap[i], *x[i, j].tolist())
            torch.testing.assert_close(chans[i, j, -3 * (1 + with_ref) :][:3], want)
            if with_ref:
                torch.testing.assert_close(chans[i, j, :2], ref[i, j])
                torch.testing.assert_close(
                    chans[i, j, -3:], _slow_read(fmap[i], *ref[i, j].tolist())
                )
    t = torch.randint(0, 100, (b,))
    q = torch.randn(b, 4)
    with torch.no_grad():  # the fast U-Net (sampling) and the module (training) agree
        fast = m(x, t, feat, q, ref)
    torch.testing.assert_close(m.unet(x, torch.cat([vec, m.cfg_encoder(q), m.time(t)], -1), chans),
                               fast, atol=1e-4, rtol=1e-4)  # fmt: skip


def test_local_features_need_images_and_a_square_map():
    with pytest.raises(ValueError, match="local"):
        DenoiserConfig(obs="points", local=4)
    with pytest.raises(ValueError, match="divisible by 4"):
        Denoiser(DenoiserConfig(image_size=62, local=4))
    cfg = CascadeConfig(dims=(16, 32, 64), obs_dim=32, local_feat=4)
    assert cfg.denoiser_config(1).local == 4 and cfg.denoiser_config(2).local == 4
