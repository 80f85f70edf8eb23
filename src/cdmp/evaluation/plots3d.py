"""3D pictures of Panda problems: the obstacles, the arm at several states of a plan (its link
skeleton and collision spheres), and the gripper's path (matplotlib 3D)."""

from __future__ import annotations

import math

import numpy as np

from cdmp.evaluation.figures import pyplot, save_figure
from cdmp.geometry.shapes3d import quat_to_matrix
from cdmp.types import Cuboid, Cylinder, PlanResult, Problem, Sphere

COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def _draw_obstacle(ax, o) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    if isinstance(o, Cuboid):
        h = np.asarray(o.size) / 2
        c = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
        c = c @ quat_to_matrix(o.quaternion).T + o.center
        faces = [[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]]
        ax.add_collection3d(
            Poly3DCollection(
                [c[f] for f in faces], facecolor="0.6", edgecolor="0.35", alpha=0.25, lw=0.3
            )
        )
        return
    u = np.linspace(0, 2 * np.pi, 16)
    if isinstance(o, Cylinder):
        z = np.linspace(-o.height / 2, o.height / 2, 2)
        uu, zz = np.meshgrid(u, z)
        loc = np.stack([o.radius * np.cos(uu), o.radius * np.sin(uu), zz], -1)
        w = loc @ quat_to_matrix(o.quaternion).T + o.center
    elif isinstance(o, Sphere):
        v = np.linspace(0, np.pi, 9)
        uu, vv = np.meshgrid(u, v)
        w = o.radius * np.stack([np.cos(uu) * np.sin(vv), np.sin(uu) * np.sin(vv), np.cos(vv)], -1)
        w = w + o.center
    else:
        return
    ax.plot_surface(w[..., 0], w[..., 1], w[..., 2], color="0.6", alpha=0.3, linewidth=0)


def _arm_drawing(robot):
    """``(skeleton(q (dof,)) -> (K, 3), tip(q (N, dof)) -> (N, 3), half-width of the view)``
    for the Panda (its grasp point) or another arm (its last link's origin)."""
    if robot is None or robot.name == "panda":
        from cdmp.robots.panda.ik import arm_skeleton, grasp_pose

        return arm_skeleton, lambda q: grasp_pose(np.asarray(q))[:, :3, 3], None
    from cdmp.robots.urdf import fk

    ch = robot.model.chain

    def skeleton(q):
        return fk(ch, np.asarray(q)[None])[0, :, :3, 3]

    def tip(q):
        return fk(ch, np.asarray(q))[:, -1, :3, 3]

    return skeleton, tip, robot.model.max_extent


def draw_problem_3d(
    ax, p: Problem, plans: dict[str, PlanResult | None], n_poses: int = 5, robot=None
) -> None:
    """One problem: its obstacles, the arm at ``n_poses`` states of the first plan (or at its
    start and goal), every plan's tip path; ``robot``: the Panda (default) or another arm."""
    arm_skeleton, tip, extent = _arm_drawing(robot)

    for o in p.obstacles:
        if not (isinstance(o, Cuboid) and o.size[0] > 2.5):  # the floor only clutters
            _draw_obstacle(ax, o)
    first = next((r for r in plans.values() if r is not None and r.trajectory is not None), None)
    traj = first.trajectory if first is not None else np.stack([p.start, p.goal])
    picks = np.unique(
        np.linspace(0, len(traj) - 1, n_poses if first is not None else 2).round().astype(int)
    )
    for j, i in enumerate(picks):
        s = arm_skeleton(traj[i])
        shade = 0.25 + 0.75 * j / max(1, len(picks) - 1)
        ax.plot(
            *s.T, "-o", color=(0.1, 0.2 + 0.4 * shade, 0.6 + 0.3 * shade), lw=2, ms=2, alpha=shade
        )
    for k, (name, r) in enumerate(plans.items()):
        if r is None or r.trajectory is None:
            continue
        ee = tip(np.asarray(r.trajectory))
        ax.plot(*ee.T, color=COLOURS[k % len(COLOURS)], lw=1.2, label=name)
    for q, m, c in ((p.start, "o", "green"), (p.goal, "*", "red")):
        g = tip(q[None])[0]
        ax.scatter(*g, marker=m, color=c, s=30)
    if extent is None:  # the Panda's procedural scenes lie in front of it
        ax.set_xlim(-0.4, 1.2)
        ax.set_ylim(-0.8, 0.8)
        ax.set_zlim(-0.1, 1.2)
        ax.set_box_aspect((1.6, 1.6, 1.3))
    else:
        ax.set_xlim(-extent, extent)
        ax.set_ylim(-extent, extent)
        ax.set_zlim(-0.1 * extent, extent)
        ax.set_box_aspect((2, 2, 1.1))
    ax.set_title(p.id, fontsize=7)
    ax.tick_params(labelsize=5)


def show_panda(ps, out, plans=None, max_problems: int = 4, title: str | None = None) -> None:
    """Up to ``max_problems`` 3D problems (the Panda's or another arm's) with their plans."""
    plt = pyplot()
    robot = None
    if ps.robot == "arm":
        from cdmp.robots import make_robot

        robot = make_robot(ps.robot, ps.robot_params)
    probs = ps.problems[:max_problems]
    cols = min(2, len(probs))
    rows = math.ceil(len(probs) / cols)
    fig = plt.figure(figsize=(4.2 * cols, 4.0 * rows))
    for i, p in enumerate(probs):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        per = {name: pl.get(p.id) for name, pl in (plans or {}).items()}
        draw_problem_3d(ax, p, per, robot=robot)
        ax.view_init(elev=25, azim=-60)
    if plans:
        h, lab = fig.axes[0].get_legend_handles_labels()
        if h:
            fig.legend(h, lab, loc="lower center", ncol=len(lab), fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    save_figure(fig, out)
    plt.close(fig)
