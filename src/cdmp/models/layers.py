"""Shared layers of the temporal U-Net (Diffuser-style): Conv1d blocks, FiLM, step embedding."""

from __future__ import annotations

import math

import torch
from torch import nn


class SinusoidalEmbedding(nn.Module):
    """Diffusion step ``t (B,)`` -> ``(B, dim)``."""

    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freq = torch.exp(
            -math.log(10000.0) * torch.arange(half, device=t.device) / max(half - 1, 1)
        )
        arg = t.float()[:, None] * freq[None]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


def _groups(ch: int) -> int:
    for g in (8, 4, 2, 1):
        if ch % g == 0:
            return g
    return 1


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish, on ``(B, C, H)``."""

    def __init__(self, cin: int, cout: int, kernel: int = 5):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv1d(cin, cout, kernel, padding=kernel // 2),
            nn.GroupNorm(_groups(cout), cout),
            nn.Mish(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class ResidualTemporalBlock(nn.Module):
    """Two Conv1d blocks with FiLM (scale, shift) from the conditioning vector between them."""

    def __init__(self, cin: int, cout: int, cond_dim: int, kernel: int = 5):
        super().__init__()
        self.b1 = Conv1dBlock(cin, cout, kernel)
        self.b2 = Conv1dBlock(cout, cout, kernel)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * cout))
        self.skip = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.b1(x)
        scale, shift = self.film(cond)[:, :, None].chunk(2, dim=1)
        h = h * (1 + scale) + shift
        return self.b2(h) + self.skip(x)


def mlp(sizes: list[int], act=nn.Mish, last_act: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or last_act:
            layers.append(act())
    return nn.Sequential(*layers)
