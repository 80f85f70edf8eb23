"""A conditional denoiser: step embedding + observation encoder + configuration encoder,
feeding a temporal U-Net through FiLM. It predicts the clean trajectory (or the noise)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from cdmp.models.encoders import (
    POINTNET_DEFAULT,
    ConfigEncoder,
    ImageEncoder,
    PointNet2Encoder,
)
from cdmp.models.fast import fast_unet
from cdmp.models.layers import SinusoidalEmbedding, mlp
from cdmp.models.unet import TemporalUnet


@dataclass
class DenoiserConfig:
    """Shapes and widths of one denoiser (one cascade level or one baseline).

    ``obs``: ``"image"`` (``(B, S, S)`` top-down occupancy) or ``"points"`` (``(B, N, dim)``
    point cloud with ``point_feat`` label channels).
    """

    state_dim: int = 2
    horizon: int = 9
    ref_dim: int = 0
    n_configs: int = 2
    obs: str = "image"
    image_size: int = 64
    point_dim: int = 2
    point_feat: int = 0
    # PointNet++: centres of its two set-abstraction layers and neighbours per centre
    pointnet: tuple[int, int, int] = POINTNET_DEFAULT
    obs_dim: int = 256
    cfg_dim: int = 128
    time_dim: int = 64
    dims: tuple[int, ...] = (32, 64, 128)
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        self.dims = tuple(self.dims)
        self.pointnet = tuple(int(v) for v in self.pointnet)
        if self.obs not in ("image", "points"):
            raise ValueError(f"obs must be 'image' or 'points', got {self.obs!r}")
        if self.horizon < 2:
            raise ValueError("horizon must be >= 2")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["dims"], d["pointnet"] = list(self.dims), list(self.pointnet)
        return d


class Denoiser(nn.Module):
    """``forward(x_t (B, H, D), t (B,), obs_feat (B, obs_dim), q (B, n_configs * D),
    ref (B, H, R) | None) -> (B, H, D)``."""

    def __init__(self, cfg: DenoiserConfig):
        super().__init__()
        self.cfg = cfg
        if cfg.obs == "image":
            self.obs_encoder: nn.Module = ImageEncoder(cfg.image_size, cfg.obs_dim)
        else:
            c1, c2, k = cfg.pointnet
            self.obs_encoder = PointNet2Encoder(
                cfg.point_dim, cfg.point_feat, cfg.obs_dim, centers=(c1, c2), k=k
            )
        self.cfg_encoder = ConfigEncoder(cfg.n_configs * cfg.state_dim, cfg.cfg_dim)
        self.time = nn.Sequential(
            SinusoidalEmbedding(cfg.time_dim), mlp([cfg.time_dim, 2 * cfg.time_dim, cfg.time_dim])
        )
        cond = cfg.obs_dim + cfg.cfg_dim + cfg.time_dim
        self.unet = TemporalUnet(cfg.state_dim, cfg.ref_dim, cond, cfg.dims)

    def encode_obs(self, obs: torch.Tensor, feat: torch.Tensor | None = None) -> torch.Tensor:
        """Once per problem; reused across diffusion steps, windows, candidates and repair."""
        if self.cfg.obs == "image":
            return self.obs_encoder(obs)
        return self.obs_encoder(obs, feat)  # a labelled cloud is split by the encoder

    def forward(
        self,
        x: torch.Tensor,
        t: torch.Tensor,
        obs_feat: torch.Tensor,
        q: torch.Tensor,
        ref: torch.Tensor | None = None,
    ) -> torch.Tensor:
        cond = torch.cat([obs_feat, self.cfg_encoder(q), self.time(t)], dim=-1)
        if not (self.training or torch.is_grad_enabled()):  # sampling: the same, faster
            return fast_unet(self.unet)(x, cond, ref)
        return self.unet(x, cond, ref)

    def n_params(self) -> int:
        return sum(p.numel() for p in self.parameters())
