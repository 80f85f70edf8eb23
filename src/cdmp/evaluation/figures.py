"""What every picture of cdmp shares: a headless matplotlib, and atomic saving."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def pyplot():
    """``matplotlib.pyplot`` on the headless Agg backend (loaded on first use)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, out: str | os.PathLike, dpi: int = 130) -> None:
    """Atomic: a reader never sees half a PNG (no suffix: ``.png``)."""
    from cdmp.io import atomic_path

    out = Path(out)
    if not out.suffix:
        out = out.with_suffix(".png")
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=dpi)


UNTIMED_FRAME_S = 0.06  # a plan without times plays one state per 60 ms


def plan_timeline(r, densify=None) -> tuple[np.ndarray, np.ndarray]:
    """The states a plan is played through and their times, ``((F, D), (F,))`` seconds: a
    timed plan's (``cdmp plan --timed``) own samples at their real times; an untimed plan's
    waypoints (``densify(traj)`` first, when given) one per :data:`UNTIMED_FRAME_S`."""
    if r.timed is not None:
        return r.timed.q, r.timed.t
    q = np.asarray(r.trajectory, dtype=np.float64)
    if densify is not None:
        q = densify(q)
    return q, np.arange(len(q)) * UNTIMED_FRAME_S


def state_at(q: np.ndarray, t: np.ndarray, when: float) -> np.ndarray:
    """The state of timeline ``(q (F, D), t (F,))`` at time ``when`` (linear between samples,
    held after the end)."""
    return np.array([np.interp(when, t, q[:, d]) for d in range(q.shape[1])])
