"""The temporal U-Net: noisy trajectory (+ reference channels) -> clean trajectory."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from cdmp.models.layers import Conv1dBlock, ResidualTemporalBlock


class TemporalUnet(nn.Module):
    """Conv1d U-Net over the horizon, FiLM-conditioned on a vector.

    Args:
        state_dim: D, channels of the trajectory.
        ref_dim: R, extra input channels (reference trajectory); 0 for none.
        cond_dim: size of the conditioning vector (step embedding + encoders).
        dims: channel widths per resolution; the horizon is halved ``len(dims) - 1`` times.
    Any horizon works: it is padded (edge values) to a multiple of ``2**(len(dims)-1)``
    and cropped back.

    ``forward(x (B, H, D), cond (B, cond_dim), ref (B, H, R) | None) -> (B, H, D)``.
    """

    def __init__(
        self,
        state_dim: int,
        ref_dim: int,
        cond_dim: int,
        dims: tuple[int, ...] = (32, 64, 128),
        kernel: int = 5,
    ):
        super().__init__()
        self.state_dim, self.ref_dim = state_dim, ref_dim
        self.n_down = len(dims) - 1
        chans = [state_dim + ref_dim, *dims]
        self.downs = nn.ModuleList()
        for i in range(len(dims)):
            last = i == len(dims) - 1
            self.downs.append(
                nn.ModuleList(
                    [
                        ResidualTemporalBlock(chans[i], chans[i + 1], cond_dim, kernel),
                        ResidualTemporalBlock(chans[i + 1], chans[i + 1], cond_dim, kernel),
                        nn.Conv1d(chans[i + 1], chans[i + 1], 3, stride=2, padding=1)
                        if not last
                        else nn.Identity(),
                    ]
                )
            )
        mid = dims[-1]
        self.mid1 = ResidualTemporalBlock(mid, mid, cond_dim, kernel)
        self.mid2 = ResidualTemporalBlock(mid, mid, cond_dim, kernel)
        self.ups = nn.ModuleList()
        for i in reversed(range(1, len(dims))):
            self.ups.append(
                nn.ModuleList(
                    [
                        ResidualTemporalBlock(dims[i] * 2, dims[i - 1], cond_dim, kernel),
                        ResidualTemporalBlock(dims[i - 1], dims[i - 1], cond_dim, kernel),
                        nn.ConvTranspose1d(dims[i - 1], dims[i - 1], 4, stride=2, padding=1),
                    ]
                )
            )
        self.final = nn.Sequential(
            Conv1dBlock(dims[0] * 2, dims[0], kernel), nn.Conv1d(dims[0], state_dim, 1)
        )

    def forward(
        self, x: torch.Tensor, cond: torch.Tensor, ref: torch.Tensor | None = None
    ) -> torch.Tensor:
        h_len = x.shape[1]
        if self.ref_dim:
            if ref is None:
                raise ValueError("this network expects reference channels")
            x = torch.cat([x, ref], dim=-1)
        h = x.transpose(1, 2)  # (B, C, H): channels-first only inside the network
        mult = 2**self.n_down
        pad = (-h_len) % mult
        if pad:
            h = F.pad(h, (0, pad), mode="replicate")
        skips = []
        for r1, r2, down in self.downs:
            h = r2(r1(h, cond), cond)
            skips.append(h)
            h = down(h)
        h = self.mid2(self.mid1(h, cond), cond)
        for r1, r2, up in self.ups:
            h = torch.cat([h, skips.pop()], dim=1)
            h = up(r2(r1(h, cond), cond))
        h = self.final(torch.cat([h, skips.pop()], dim=1))
        return h[:, :, :h_len].transpose(1, 2)
