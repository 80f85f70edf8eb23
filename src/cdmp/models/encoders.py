"""Observation encoders (top-down image CNN, PointNet++) and the configuration encoder."""

from __future__ import annotations

import numba as nb
import numpy as np
import torch
from torch import nn

from cdmp.models.layers import mlp


class ImageEncoder(nn.Module):
    """Top-down images ``(B, C, S, S)`` (an occupancy image ``(B, S, S)`` for ``C`` = 1) ->
    ``(B, out_dim)``.

    Strided convolutions, then a linear layer over the flattened map, which keeps *where*
    obstacles are (a global pool would throw that away). CoordConv channels make the position
    explicit to the first layer.

    ``local`` > 0: a map of ``local`` channels at a quarter of the size (after the second
    convolution, one 1 x 1 convolution) is appended, flattened: ``(B, out_dim + local *
    (size / 4)²)``, for a denoiser to read at each state (:meth:`split`).
    """

    def __init__(
        self,
        size: int = 64,
        out_dim: int = 256,
        width: int = 16,
        channels: int = 1,
        local: int = 0,
    ):
        super().__init__()
        if local and size % 4:
            raise ValueError(f"local features need an image size divisible by 4, got {size}")
        # no normalisation layers: GroupNorm on 2D maps costs more than the convolutions on a CPU
        chans = [channels + 2, width, 2 * width, 4 * width, 4 * width]
        layers: list[nn.Module] = []
        for i in range(4):
            layers += [nn.Conv2d(chans[i], chans[i + 1], 3, stride=2, padding=1), nn.Mish()]
        self.conv = nn.Sequential(*layers)
        s = size // 16
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(chans[-1] * s * s, out_dim), nn.Mish())
        ys, xs = torch.meshgrid(
            torch.linspace(1, -1, size), torch.linspace(-1, 1, size), indexing="ij"
        )
        self.register_buffer("coords", torch.stack([xs, ys])[None], persistent=False)
        self.out_dim, self.local, self.local_size = out_dim, local, size // 4
        self.local_head = nn.Conv2d(chans[2], local, 1) if local else None

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        if img.dim() == 3:
            img = img[:, None]
        x = torch.cat([img, self.coords.expand(img.shape[0], -1, -1, -1)], dim=1)
        if not self.local:
            return self.head(self.conv(x))
        h = self.conv[:4](x)  # (B, 2 width, S / 4, S / 4): two strided convolutions
        out = self.head(self.conv[4:](h))
        return torch.cat([out, self.local_head(h).flatten(1)], dim=1)

    def split(self, feat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``forward``'s output ``(B, F)`` -> the global vector ``(B, out_dim)`` and the local
        map ``(B, local, S / 4, S / 4)`` (None without local features)."""
        if not self.local:
            return feat, None
        s = self.local_size
        return feat[:, : self.out_dim], feat[:, self.out_dim :].reshape(-1, self.local, s, s)


# ---------------------------------------------------------------------------------------------
# PointNet++ (pure torch)
# ---------------------------------------------------------------------------------------------


def farthest_point_sample(
    xyz: torch.Tensor, m: int, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Indices ``(B, m)`` of ``m`` points of ``xyz (B, N, C)`` spread by farthest-point
    sampling; the first point is random (from ``generator``) or index 0 when none is given."""
    b, n, _ = xyz.shape
    if generator is None:
        far = torch.zeros(b, dtype=torch.long, device=xyz.device)
    else:
        far = torch.randint(0, n, (b,), generator=generator).to(xyz.device)
    if xyz.device.type == "cpu" and m > 0:  # one kernel, not m rounds of tensor operations
        x = np.ascontiguousarray(xyz.detach().numpy())
        return torch.from_numpy(_fps_nb(x, m, far.numpy().astype(np.int64)))
    return _fps_torch(xyz, m, far)


def _fps_torch(xyz: torch.Tensor, m: int, far: torch.Tensor) -> torch.Tensor:
    """:func:`farthest_point_sample` in tensor operations (any device; the CPU kernel's
    reference), from the first points ``far (B,)``."""
    b, n, _ = xyz.shape
    idx = torch.zeros(b, m, dtype=torch.long, device=xyz.device)
    dist = torch.full((b, n), float("inf"), dtype=xyz.dtype, device=xyz.device)
    ar = torch.arange(b, device=xyz.device)
    for i in range(m):
        idx[:, i] = far
        d = ((xyz - xyz[ar, far][:, None]) ** 2).sum(-1)
        dist = torch.minimum(dist, d)
        far = dist.argmax(-1)
    return idx


@nb.njit(cache=True)
def _fps_nb(xyz, m, first):
    """Farthest-point sampling of ``xyz (B, N, C)`` from ``first (B,)`` -> ``(B, m)`` int64:
    :func:`_fps_torch`'s indices (the squared distances summed in the same order and in the
    points' own precision, the first of equal maxima)."""
    b, n, c = xyz.shape
    idx = np.zeros((b, m), np.int64)
    dist = np.empty(n, xyz.dtype)
    zero = xyz[0, 0, 0] - xyz[0, 0, 0]  # 0 in the points' precision
    for k in range(b):
        dist[:] = np.inf
        far = first[k]
        for i in range(m):
            idx[k, i] = far
            best, arg = -1.0, 0
            for p in range(n):
                d = zero
                for a in range(c):
                    t = xyz[k, p, a] - xyz[k, far, a]
                    d += t * t
                if d < dist[p]:
                    dist[p] = d
                if dist[p] > best:
                    best, arg = dist[p], p
            far = arg
    return idx


def ball_query(xyz: torch.Tensor, centers: torch.Tensor, radius: float, k: int) -> torch.Tensor:
    """For each of ``centers (B, M, C)``, ``k`` indices into ``xyz (B, N, C)`` within ``radius``
    (the nearest first; short neighbourhoods repeat their nearest point) -> ``(B, M, k)``."""
    d = torch.cdist(centers, xyz)  # (B, M, N)
    k = min(k, xyz.shape[1])
    dk, ik = d.topk(k, dim=-1, largest=False)
    nearest = ik[..., :1].expand_as(ik)
    return torch.where(dk <= radius, ik, nearest)


def _gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``x (B, N, C)``, ``idx (B, ...)`` -> ``(B, ..., C)``."""
    b = x.shape[0]
    flat = idx.reshape(b, -1)
    out = torch.gather(x, 1, flat[..., None].expand(-1, -1, x.shape[-1]))
    return out.reshape(*idx.shape, x.shape[-1])


class SetAbstraction(nn.Module):
    """Sample centres (FPS), group neighbours (ball query), shared MLP, max-pool."""

    def __init__(
        self, n_centers: int, radius: float, k: int, cin: int, widths: list[int], dim: int
    ):
        super().__init__()
        self.m, self.r, self.k, self.dim = n_centers, radius, k, dim
        # ReLU as PointNet++ has it: on a CPU, Mish over B x M x k points cost ~40 % of a step
        self.mlp = mlp([cin + dim, *widths], act=nn.ReLU, last_act=True)

    def forward(self, xyz: torch.Tensor, feat: torch.Tensor | None):
        centers = _gather(xyz, farthest_point_sample(xyz, min(self.m, xyz.shape[1])))
        idx = ball_query(xyz, centers, self.r, self.k)
        local = _gather(xyz, idx) - centers[:, :, None]  # (B, M, k, dim)
        if feat is not None:
            local = torch.cat([local, _gather(feat, idx)], dim=-1)
        return centers, self.mlp(local).max(dim=2).values


# PointNet++ size: centres of the two set-abstraction layers, neighbours per centre
POINTNET_DEFAULT: tuple[int, int, int] = (256, 64, 32)


class PointNet2Encoder(nn.Module):
    """Point cloud ``(B, N, dim)`` (+ per-point features ``(B, N, F)``, e.g. robot/obstacle
    labels) -> ``(B, out_dim)``: two set-abstraction layers and a global one."""

    def __init__(
        self,
        dim: int = 3,
        feat_dim: int = 0,
        out_dim: int = 256,
        centers: tuple[int, int] = POINTNET_DEFAULT[:2],
        radii: tuple[float, float] = (0.1, 0.3),
        k: int = POINTNET_DEFAULT[2],
        width: int = 64,
    ):
        super().__init__()
        self.sa1 = SetAbstraction(centers[0], radii[0], k, feat_dim, [width, width], dim)
        self.sa2 = SetAbstraction(centers[1], radii[1], k, width, [2 * width, 2 * width], dim)
        self.glob = mlp([2 * width + dim, 4 * width, out_dim], act=nn.ReLU, last_act=True)
        self.out_dim = out_dim
        self.dim, self.feat_dim = dim, feat_dim

    def forward(self, xyz: torch.Tensor, feat: torch.Tensor | None = None) -> torch.Tensor:
        """``xyz (B, N, dim)`` and ``feat (B, N, F)``, or one labelled cloud
        ``(B, N, dim + F)`` whose last ``F`` columns are the features."""
        if feat is None and self.feat_dim and xyz.shape[-1] == self.dim + self.feat_dim:
            xyz, feat = xyz[..., : self.dim], xyz[..., self.dim :]
        c1, f1 = self.sa1(xyz, feat)
        c2, f2 = self.sa2(c1, f1)
        return self.glob(torch.cat([c2, f2], dim=-1)).max(dim=1).values


class ConfigEncoder(nn.Module):
    """Configurations (start, goal, sub-goals) ``(B, n * D)`` -> ``(B, out_dim)``."""

    def __init__(self, in_dim: int, out_dim: int = 128):
        super().__init__()
        self.net = mlp([in_dim, 256, out_dim], last_act=True)
        self.out_dim = out_dim

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        return self.net(q)
