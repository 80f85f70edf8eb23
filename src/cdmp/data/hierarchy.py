"""Hierarchy levels from expert trajectories: sub-sampling with several start offsets,
windows for the lower levels, linear densification of reference points, stitching.

Trajectories are ``(B, T + 1, D)`` with ``T`` divisible by every level's step ``n_k``.
"""

from __future__ import annotations

import numpy as np
import torch


def subsample(traj: np.ndarray, n: int, offset: int = 0) -> np.ndarray:
    """Every ``n``-th state from ``offset``, then the goal, padded with the goal to
    ``T / n + 1`` states: ``(B, T + 1, D) -> (B, T / n + 1, D)``.

    A non-zero offset gives a distinct coarse trajectory whose first state is state
    ``offset`` of the expert plan and whose last step (to the goal) is shorter.
    """
    traj = np.asarray(traj)
    t = traj.shape[1] - 1
    if t % n:
        raise ValueError(f"T = {t} is not divisible by n = {n}")
    if not 0 <= offset < n:
        raise ValueError(f"offset must be in [0, {n}), got {offset}")
    idx = list(range(offset, t + 1, n))
    if idx[-1] != t:
        idx.append(t)
    h = t // n + 1
    idx += [t] * (h - len(idx))
    return traj[:, idx]


def subsample_offsets(traj: np.ndarray, n: int, offsets: np.ndarray) -> np.ndarray:
    """Per-row offsets: ``traj (B, T + 1, D)``, ``offsets (B,)`` -> ``(B, T / n + 1, D)``."""
    traj = np.asarray(traj)
    t = traj.shape[1] - 1
    h = t // n + 1
    idx = offsets[:, None] + n * np.arange(h)[None]
    idx = np.minimum(idx, t)  # past the end: the goal (offset > 0 ends one step short)
    return np.take_along_axis(traj, idx[:, :, None], axis=1)


def densify(coarse: torch.Tensor, r: int) -> torch.Tensor:
    """Linear interpolation of ``coarse (B, L, D)`` to ``(B, (L - 1) * r + 1, D)``."""
    a, b = coarse[:, :-1], coarse[:, 1:]
    s = torch.arange(r, dtype=coarse.dtype, device=coarse.device) / r  # (r,)
    seg = a[:, :, None] + s[None, None, :, None] * (b - a)[:, :, None]  # (B, L-1, r, D)
    out = seg.reshape(coarse.shape[0], -1, coarse.shape[-1])
    return torch.cat([out, coarse[:, -1:]], dim=1)


def coarse_windows(coarse: torch.Tensor) -> torch.Tensor:
    """``(B, L, D)`` with ``L`` odd -> ``(B, (L - 1) / 2, 3, D)``: states ``2w, 2w+1, 2w+2``."""
    n = coarse.shape[1]
    if n % 2 != 1:
        raise ValueError(f"need an odd number of coarse states, got {n}")
    w = (n - 1) // 2
    idx = 2 * torch.arange(w)[:, None] + torch.arange(3)[None]
    return coarse[:, idx]


def stitch(windows: torch.Tensor) -> torch.Tensor:
    """``(B, W, M, D)`` windows that share end states -> ``(B, W * (M - 1) + 1, D)``."""
    b, w, m, d = windows.shape
    body = windows[:, :, :-1].reshape(b, w * (m - 1), d)
    return torch.cat([body, windows[:, -1, -1:]], dim=1)


def resample_index(traj: torch.Tensor, n: int) -> torch.Tensor:
    """``(B, M, D) -> (B, n, D)`` by linear interpolation over the state index."""
    m = traj.shape[1]
    pos = torch.linspace(0, m - 1, n, dtype=traj.dtype, device=traj.device)
    lo = pos.floor().long().clamp(max=m - 1)
    hi = (lo + 1).clamp(max=m - 1)
    f = (pos - lo.to(pos.dtype))[None, :, None]
    return traj[:, lo] * (1 - f) + traj[:, hi] * f
