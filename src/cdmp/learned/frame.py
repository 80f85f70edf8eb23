"""Maps of other sizes: a 2D problem whose workspace or disk differs from the frame a learned
planner was trained in is planned in that frame and its plan mapped back.

The map is a similarity (one uniform scale and a shift), so a plan is collision-free in one
frame exactly when it is in the other. The problem's bounds are scaled to fit the training box
(the longer side spans it, centred); where they fill it only in part, walls cover the rest, so
the disk stays inside the problem's own bounds. The disk's radius scales with the map: a disk
no larger than the training one is planned as it is (the planner keeps the clearance it
learned, which is at least enough); a disk more than :data:`RADIUS_SLACK` times the training
one, after the map, is refused with a message that says why, never planned silently wrong.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cdmp.io import InputError
from cdmp.robots.disk2d import Disk2D
from cdmp.types import Box2D, Circle, Problem

RADIUS_SLACK = 1.5  # a mapped disk up to this many times the training one is planned
SAME = 1e-9  # frames this close are one frame (no map)


@dataclass(frozen=True)
class Frame2D:
    """``x_train = (x - src) * scale + dst`` for points ``x (..., 2)``; ``walls``: boxes in
    the training frame that cover the training box outside the problem's mapped bounds."""

    scale: float
    src: np.ndarray  # (2,) the problem's bounds' centre
    dst: np.ndarray  # (2,) the training box's centre
    walls: tuple[Box2D, ...] = ()

    def forward(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, dtype=np.float64) - self.src) * self.scale + self.dst

    def back(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, dtype=np.float64) - self.dst) / self.scale + self.src


def frame_for(robot, lower, upper, radius: float) -> Frame2D | None:
    """The map of ``robot``'s (a :class:`Disk2D`) workspace into a training frame (``lower,
    upper (2,)``, a disk of ``radius``), None when they are the same frame; raises
    :class:`~cdmp.io.InputError` (field ``robot_params.radius``) when the mapped disk is too
    large for what the planner learned. A robot that is not a 2D disk has no map (None)."""
    if getattr(robot, "name", None) != "disk2d":
        return None
    lo, hi = np.asarray(robot.lower, float), np.asarray(robot.upper, float)
    tlo, thi = np.asarray(lower, float), np.asarray(upper, float)
    same = np.allclose(lo, tlo, atol=SAME) and np.allclose(hi, thi, atol=SAME)
    if same and abs(robot.radius - radius) <= SAME:
        return None
    scale = float(np.min((thi - tlo) / (hi - lo)))
    mapped = robot.radius * scale
    if mapped > RADIUS_SLACK * radius + SAME:
        width = float(np.max(hi - lo))
        raise InputError(
            None,
            f"the disk (radius {robot.radius:g}) is {robot.radius / width:.2%} of the "
            f"workspace's longer side ({width:g}); this checkpoint learned a disk of "
            f"{radius / float(np.max(thi - tlo)):.2%} and plans up to {RADIUS_SLACK:g} times "
            f"that; train a checkpoint for this robot or use a classical planner",
            field="robot_params.radius",
        )
    src, dst = (lo + hi) / 2, (tlo + thi) / 2
    mlo, mhi = (lo - src) * scale + dst, (hi - src) * scale + dst
    walls = []
    for k in range(2):  # the strips of the training box the problem's bounds leave out
        other = 1 - k
        span = thi[other] - tlo[other]
        mid = (tlo[other] + thi[other]) / 2
        for a, b in ((tlo[k], mlo[k]), (mhi[k], thi[k])):
            if b - a > SAME:
                c = np.empty(2)
                c[k], c[other] = (a + b) / 2, mid
                size = np.empty(2)
                size[k], size[other] = b - a, span
                walls.append(Box2D(tuple(c.tolist()), tuple(size.tolist()), 0.0))
    return Frame2D(scale, src, dst, tuple(walls))


def into_frame(problem: Problem, robot, frame: Frame2D, lower, upper) -> tuple[Problem, Disk2D]:
    """``problem`` and ``robot`` as the training frame sees them (obstacles, cloud, start,
    goal mapped; the walls added; a disk of the mapped radius in the training box)."""
    s = frame.scale
    obstacles = []
    for o in problem.obstacles:
        if isinstance(o, Box2D):
            c = frame.forward(o.center)
            obstacles.append(Box2D(tuple(c.tolist()), tuple((np.asarray(o.size) * s).tolist()),
                                   o.angle))  # fmt: skip
        elif isinstance(o, Circle):
            obstacles.append(Circle(tuple(frame.forward(o.center).tolist()), o.radius * s))
        else:
            raise InputError(None, f"a 2D problem holds a {type(o).__name__}", field="obstacles")
    cloud = None
    if problem.pointcloud is not None:
        cloud = np.asarray(problem.pointcloud, dtype=np.float64).copy()
        cloud[:, :2] = frame.forward(cloud[:, :2])
        if frame.walls:  # the walls seen as the image sees boxes: their pixels filled
            cloud = np.concatenate([cloud, _wall_points(frame.walls, cloud.shape[1])])
    mapped = Problem(
        problem.id,
        obstacles + list(frame.walls),
        frame.forward(problem.start),
        frame.forward(problem.goal),
        cloud,
    )
    box = np.stack([np.asarray(lower, float), np.asarray(upper, float)])
    return mapped, Disk2D(robot.radius * s, box, robot.goal_tolerance * s)


def _wall_points(walls, cols: int, step: float = 0.01) -> np.ndarray:
    """Points filling each wall box on a grid of ``step`` (an observed cloud's walls)."""
    pts = []
    for w in walls:
        (cx, cy), (sx, sy) = w.center, w.size
        xs = np.arange(cx - sx / 2, cx + sx / 2 + step / 2, step)
        ys = np.arange(cy - sy / 2, cy + sy / 2 + step / 2, step)
        gx, gy = np.meshgrid(xs, ys)
        pts.append(np.c_[gx.ravel(), gy.ravel()])
    out = np.concatenate(pts)
    if cols > 2:  # labelled rows: obstacle points
        out = np.c_[out, np.ones((len(out), cols - 2))]
    return out


def plan_back(frame: Frame2D, traj: np.ndarray | None, problem: Problem) -> np.ndarray | None:
    """A plan made in the training frame, in the problem's own units (its ends exactly the
    problem's start and goal)."""
    if traj is None:
        return None
    out = frame.back(traj)
    out[0], out[-1] = problem.start, problem.goal
    return out
