"""A conditional denoiser: step embedding + observation encoder + configuration encoder,
feeding a temporal U-Net through FiLM. It predicts the clean trajectory (or the noise)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
import torch.nn.functional as F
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

    ``local`` > 0 (images only): the image encoder also makes a map of ``local`` channels
    at a quarter of the image's size, and the U-Net reads it at each state's position (the
    first two of its channels, in the image's frame: [-1, 1]², y up), bilinearly, as
    ``local`` extra input channels, and as many again at each reference state (lower levels):
    what lies around each state, not only the whole map's summary.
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
    local: int = 0
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        self.dims = tuple(self.dims)
        self.pointnet = tuple(int(v) for v in self.pointnet)
        if self.obs not in ("image", "points"):
            raise ValueError(f"obs must be 'image' or 'points', got {self.obs!r}")
        if self.local < 0 or (self.local and (self.obs != "image" or self.state_dim < 2)):
            raise ValueError(
                f"local features ({self.local}) need image observations and planar states"
            )
        if self.horizon < 2:
            raise ValueError("horizon must be >= 2")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["dims"], d["pointnet"] = list(self.dims), list(self.pointnet)
        return d


# what local features add to a denoiser without them (``load_init``'s ``widen``): the
# encoder's local head, and the U-Net's first block, whose inputs they extend
LOCAL_FEATURE_WEIGHTS = ("obs_encoder.local_head.", "unet.downs.0.0.")


class Denoiser(nn.Module):
    """``forward(x_t (B, H, D), t (B,), obs_feat (B, F), q (B, n_configs * D),
    ref (B, H, R) | None) -> (B, H, D)``; ``obs_feat`` is :meth:`encode_obs`'s (``F`` =
    ``obs_dim``, plus the local map's size with local features)."""

    def __init__(self, cfg: DenoiserConfig):
        super().__init__()
        self.cfg = cfg
        if cfg.obs == "image":
            self.obs_encoder: nn.Module = ImageEncoder(cfg.image_size, cfg.obs_dim, local=cfg.local)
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
        n_local = cfg.local * (2 if cfg.ref_dim else 1)
        self.unet = TemporalUnet(cfg.state_dim, cfg.ref_dim + n_local, cond, cfg.dims)

    def encode_obs(self, obs: torch.Tensor, feat: torch.Tensor | None = None) -> torch.Tensor:
        """Once per problem; reused across diffusion steps, windows, candidates and repair.
        ``(B, obs_dim)``, or ``(B, obs_dim + local * (S / 4)²)`` with local features (the map
        flattened after the vector, so that callers repeat and expand rows alike)."""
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
        if self.cfg.local:
            obs_feat, ref = self._read_local(x, obs_feat, ref)
        cond = torch.cat([obs_feat, self.cfg_encoder(q), self.time(t)], dim=-1)
        if not (self.training or torch.is_grad_enabled()):  # sampling: the same, faster
            return fast_unet(self.unet)(x, cond, ref)
        return self.unet(x, cond, ref)

    def _read_local(
        self, x: torch.Tensor, obs_feat: torch.Tensor, ref: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The local map read at the states of ``x (B, H, D)`` (and of ``ref (B, H, R)``) ->
        the global features ``(B, obs_dim)`` and the reference channels with the local ones
        after them ``(B, H, R + local * (1 or 2))``. Positions past the frame read its edge."""
        vec, fmap = self.obs_encoder.split(obs_feat)
        chans = [] if ref is None else [ref]
        for at in [x] if ref is None else [x, ref]:
            # grid_sample's (u, v): u = x, v = -y (row 0 of the image is the frame's top)
            grid = torch.stack([at[..., 0], -at[..., 1]], dim=-1)[:, :, None]  # (B, H, 1, 2)
            read = F.grid_sample(fmap, grid, align_corners=False, padding_mode="border")
            chans.append(read[..., 0].transpose(1, 2))  # (B, C, H, 1) -> (B, H, C)
        return vec, torch.cat(chans, dim=-1)

    def n_params(self) -> int:
        return sum(p.numel() for p in self.parameters())
