"""States to [-1, 1] and back, by the robot's limits: the one normalisation every learned
model uses (networks see normalised states; checks and files see world units)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch


class Normalizer:
    """``norm``: world units ``(..., D)`` -> [-1, 1]; ``denorm``: back. Takes a numpy array
    (float64 limits) or a torch tensor (float32 limits on ``device``, made once)."""

    def __init__(self, lower: Sequence[float], upper: Sequence[float], device="cpu"):
        self.lower = np.asarray(lower, dtype=np.float64)
        self.upper = np.asarray(upper, dtype=np.float64)
        if self.lower.shape != self.upper.shape or np.any(self.upper <= self.lower):
            raise ValueError(f"limits must satisfy lower < upper, got {lower} and {upper}")
        self.lo = torch.tensor(self.lower.tolist(), dtype=torch.float32, device=device)
        self.hi = torch.tensor(self.upper.tolist(), dtype=torch.float32, device=device)
        self._on: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}

    def _limits(self, x):
        if isinstance(x, np.ndarray):
            return self.lower, self.upper
        if x.device != self.lo.device:  # a tensor elsewhere (a loss on the GPU): copies kept
            key = str(x.device)
            if key not in self._on:
                self._on[key] = (self.lo.to(x.device), self.hi.to(x.device))
            return self._on[key]
        return self.lo, self.hi

    def norm(self, q):
        lo, hi = self._limits(q)
        return 2 * (q - lo) / (hi - lo) - 1

    def denorm(self, x):
        lo, hi = self._limits(x)
        return (x + 1) / 2 * (hi - lo) + lo
