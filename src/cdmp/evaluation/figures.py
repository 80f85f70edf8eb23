"""What every picture of cdmp shares: a headless matplotlib, and atomic saving."""

from __future__ import annotations

import os
from pathlib import Path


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
