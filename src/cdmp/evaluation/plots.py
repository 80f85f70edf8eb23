"""Pictures of problems and plans (matplotlib, headless)."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import numpy as np

from cdmp.evaluation.figures import pyplot, save_figure
from cdmp.types import Box2D, Circle, PlanResult, ProblemSet


def draw_problem_2d(
    ax,
    problem,
    bounds,
    radius: float,
    plans: dict[str, PlanResult] | None = None,
    colors: Sequence[str] = (
        "tab:blue",
        "tab:orange",
        "tab:green",
        "tab:red",
        "tab:purple",
        "tab:brown",
    ),
) -> None:
    from matplotlib.patches import Circle as CirclePatch
    from matplotlib.patches import Polygon

    for o in problem.obstacles:
        if isinstance(o, Box2D):
            hx, hy = o.size[0] / 2, o.size[1] / 2
            c, s = math.cos(o.angle), math.sin(o.angle)
            corners = [
                (o.center[0] + c * x - s * y, o.center[1] + s * x + c * y)
                for x, y in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))
            ]
            ax.add_patch(Polygon(corners, closed=True, color="0.35"))
        elif isinstance(o, Circle):
            ax.add_patch(CirclePatch(o.center, o.radius, color="0.35"))
    for k, (name, r) in enumerate((plans or {}).items()):
        if r is None or r.trajectory is None:
            continue
        t = np.asarray(r.trajectory)
        lw = max(0.8, 2.4 - 0.6 * k)  # the first planner drawn widest, so none hides another
        ax.plot(t[:, 0], t[:, 1], "-", color=colors[k % len(colors)], lw=lw, label=name)
        ax.plot(t[:, 0], t[:, 1], ".", color=colors[k % len(colors)], ms=2)
    ax.add_patch(CirclePatch(problem.start, radius, color="tab:green", zorder=5))
    ax.add_patch(CirclePatch(problem.goal, radius, fill=False, ec="tab:red", lw=1.5, zorder=5))
    ax.plot(*problem.goal, "x", color="tab:red", ms=4, zorder=6)
    if problem.pointcloud is not None:
        pc = np.asarray(problem.pointcloud)
        ax.plot(pc[:, 0], pc[:, 1], ".", color="k", ms=0.5)
    (x0, y0), (x1, y1) = bounds
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(problem.id, fontsize=6)


def show_problems(
    ps: ProblemSet,
    out: str | os.PathLike,
    plans: dict[str, dict[str, PlanResult]] | None = None,
    max_problems: int = 16,
    title: str | None = None,
) -> None:
    """A grid of up to ``max_problems`` problems, each with every planner's path."""
    if ps.robot == "panda":
        from cdmp.evaluation.plots3d import show_panda

        return show_panda(ps, out, plans, min(max_problems, 4), title)
    plt = pyplot()
    probs = ps.problems[:max_problems]
    n = len(probs)
    cols = min(4, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.6 * rows), squeeze=False)
    radius = float(ps.robot_params.get("radius", 0.03))
    for ax, p in zip(axes.flat, probs):
        per = {name: pl.get(p.id) for name, pl in (plans or {}).items()}
        draw_problem_2d(ax, p, ps.bounds, radius, per)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    if plans:
        handles, labels = [], []
        for ax in axes.flat:
            h, lab = ax.get_legend_handles_labels()
            for hh, ll in zip(h, lab):
                if ll not in labels:
                    handles.append(hh)
                    labels.append(ll)
        if handles:
            fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0.04 if plans else 0, 1, 1))
    save_figure(fig, out)
    plt.close(fig)
