"""Pictures of problems and plans (matplotlib, headless)."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import numpy as np

from cdmp.evaluation.figures import pyplot, save_figure
from cdmp.types import Box2D, Circle, PlanResult, ProblemSet

COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def draw_problem_2d(
    ax,
    problem,
    bounds,
    radius: float,
    plans: dict[str, PlanResult] | None = None,
    colors: Sequence[str] = COLORS,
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
    if ps.robot in ("panda", "arm"):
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


def animate_problems_2d(
    ps: ProblemSet,
    out: str | os.PathLike,
    plans: dict[str, dict[str, PlanResult]],
    max_problems: int = 4,
    fps: int = 20,
) -> None:
    """An animated GIF of up to ``max_problems`` 2D problems: each planner's disk moves along
    its plan at the plan's real speed when it is timed (``cdmp plan --timed``), else one
    waypoint per :data:`~cdmp.evaluation.figures.UNTIMED_FRAME_S`. Written atomically."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.patches import Circle as CirclePatch

    from cdmp.evaluation.figures import plan_timeline, state_at
    from cdmp.io import atomic_path

    plt = pyplot()
    probs = ps.problems[:max_problems]
    cols = min(4, len(probs))
    rows = math.ceil(len(probs) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.8 * rows), squeeze=False)
    radius = float(ps.robot_params.get("radius", 0.03))
    movers = []  # (disk, (q, t))
    for ax, p in zip(axes.flat, probs):
        per = {name: pl.get(p.id) for name, pl in plans.items()}
        draw_problem_2d(ax, p, ps.bounds, radius, per)
        for k, r in enumerate(per.values()):
            if r is not None and r.trajectory is not None:
                q, t = plan_timeline(r)
                disk = CirclePatch(q[0], radius, color=COLORS[k % len(COLORS)], zorder=7)
                ax.add_patch(disk)
                movers.append((disk, q, t))
    for ax in list(axes.flat)[len(probs) :]:
        ax.axis("off")
    end = max((t[-1] for _, _, t in movers), default=0.0)
    clock = fig.suptitle("", fontsize=9)
    fig.tight_layout()

    def frame(i: int):
        now = i / fps
        for disk, q, t in movers:
            disk.center = tuple(state_at(q, t, now))
        clock.set_text(f"t = {now:.2f} s")
        return [d for d, _, _ in movers] + [clock]

    anim = FuncAnimation(fig, frame, frames=int(math.ceil(end * fps)) + fps // 2 + 1)
    with atomic_path(out) as tmp:
        anim.save(tmp, writer=PillowWriter(fps=fps))
    plt.close(fig)
