"""2D scenes as packed arrays, and their signed distances (numpy reference, numba fast path).

A scene is packed as ``boxes (B, 6)``: ``cx, cy, hx, hy, cos(angle), sin(angle)`` (half side
lengths) and ``circles (C, 3)``: ``cx, cy, r``. The signed distance is negative inside.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numba as nb
import numpy as np

from cdmp.types import Box2D, Circle, Obstacle


@dataclass(frozen=True)
class Scene2D:
    """Packed 2D obstacles: ``boxes (B, 6)`` and ``circles (C, 3)``, float64."""

    boxes: np.ndarray
    circles: np.ndarray

    @staticmethod
    def from_obstacles(obstacles: Sequence[Obstacle]) -> Scene2D:
        boxes = [
            (
                o.center[0],
                o.center[1],
                o.size[0] / 2,
                o.size[1] / 2,
                np.cos(o.angle),
                np.sin(o.angle),
            )
            for o in obstacles
            if isinstance(o, Box2D)
        ]
        circles = [(o.center[0], o.center[1], o.radius) for o in obstacles if isinstance(o, Circle)]
        others = [o for o in obstacles if not isinstance(o, Box2D | Circle)]
        if others:
            raise ValueError(f"not a 2D obstacle: {others[0].type}")
        return Scene2D(
            np.asarray(boxes, dtype=np.float64).reshape(-1, 6),
            np.asarray(circles, dtype=np.float64).reshape(-1, 3),
        )

    @property
    def n_obstacles(self) -> int:
        return len(self.boxes) + len(self.circles)


# ---------------------------------------------------------------------------------------------
# numpy reference (vectorised over points x obstacles; clear, not the fast path)
# ---------------------------------------------------------------------------------------------


def sdf_np(scene: Scene2D, points: np.ndarray) -> np.ndarray:
    """Signed distance of ``points (N, 2)`` to the union of the scene's obstacles -> ``(N,)``.

    ``+inf`` for an empty scene.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    out = np.full(len(p), np.inf)
    if len(scene.boxes):
        b = scene.boxes
        dx = p[:, None, 0] - b[None, :, 0]
        dy = p[:, None, 1] - b[None, :, 1]
        lx = b[:, 4] * dx + b[:, 5] * dy  # rotate into the box frame by -angle
        ly = -b[:, 5] * dx + b[:, 4] * dy
        qx = np.abs(lx) - b[:, 2]
        qy = np.abs(ly) - b[:, 3]
        outside = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0))
        inside = np.minimum(np.maximum(qx, qy), 0)
        out = np.minimum(out, (outside + inside).min(axis=1))
    if len(scene.circles):
        c = scene.circles
        d = np.hypot(p[:, None, 0] - c[None, :, 0], p[:, None, 1] - c[None, :, 1]) - c[None, :, 2]
        out = np.minimum(out, d.min(axis=1))
    return out


# ---------------------------------------------------------------------------------------------
# numba kernels (the fast path; tests check them against the numpy reference)
# ---------------------------------------------------------------------------------------------


@nb.njit(cache=True, inline="always")
def _box_sdf(x, y, b):
    dx = x - b[0]
    dy = y - b[1]
    lx = b[4] * dx + b[5] * dy
    ly = -b[5] * dx + b[4] * dy
    qx = abs(lx) - b[2]
    qy = abs(ly) - b[3]
    ox = qx if qx > 0.0 else 0.0
    oy = qy if qy > 0.0 else 0.0
    m = qx if qx > qy else qy
    return np.sqrt(ox * ox + oy * oy) + (m if m < 0.0 else 0.0)


@nb.njit(cache=True, inline="always")
def _circle_sdf(x, y, c):
    return np.sqrt((x - c[0]) ** 2 + (y - c[1]) ** 2) - c[2]


@nb.njit(cache=True)
def sdf_points_nb(points, boxes, circles):
    """Signed distance of ``points (N, 2)`` -> ``(N,)``; ``+inf`` with no obstacles."""
    n = points.shape[0]
    out = np.empty(n)
    for i in range(n):
        x = points[i, 0]
        y = points[i, 1]
        best = np.inf
        for j in range(boxes.shape[0]):
            d = _box_sdf(x, y, boxes[j])
            if d < best:
                best = d
        for j in range(circles.shape[0]):
            d = _circle_sdf(x, y, circles[j])
            if d < best:
                best = d
        out[i] = best
    return out


@nb.njit(cache=True)
def point_free(x, y, boxes, circles, radius, lo, hi):
    """A disk of ``radius`` at ``(x, y)`` is in bounds and touches no obstacle."""
    if not (lo[0] + radius <= x <= hi[0] - radius and lo[1] + radius <= y <= hi[1] - radius):
        return False
    for j in range(boxes.shape[0]):
        b = boxes[j]
        # cheap bounding-square reject before the exact distance
        rr = radius + b[2] + b[3]
        if abs(x - b[0]) < rr and abs(y - b[1]) < rr and _box_sdf(x, y, b) <= radius:
            return False
    for j in range(circles.shape[0]):
        c = circles[j]
        rr = radius + c[2]
        if (x - c[0]) ** 2 + (y - c[1]) ** 2 <= rr * rr:
            return False
    return True


@nb.njit(cache=True)
def points_free_nb(points, boxes, circles, radius, lo, hi):
    """``True`` where a disk of ``radius`` at each of ``points (N, 2)`` is free and in bounds.

    Stops at the first obstacle that collides; that early exit is what makes it fast.
    """
    n = points.shape[0]
    out = np.empty(n, dtype=np.bool_)
    for i in range(n):
        out[i] = point_free(points[i, 0], points[i, 1], boxes, circles, radius, lo, hi)
    return out


@nb.njit(cache=True, inline="always")
def _point_segment_dist(px, py, ax, ay, bx, by):
    vx = bx - ax
    vy = by - ay
    ll = vx * vx + vy * vy
    t = 0.0
    if ll > 0.0:
        t = ((px - ax) * vx + (py - ay) * vy) / ll
        t = min(1.0, max(0.0, t))
    dx = ax + t * vx - px
    dy = ay + t * vy - py
    return np.sqrt(dx * dx + dy * dy)


@nb.njit(cache=True, inline="always")
def _segment_box_dist(ax, ay, bx, by, b):
    """Exact distance between segment ab and a rotated box (0 if they meet)."""
    # into the box frame
    dx = ax - b[0]
    dy = ay - b[1]
    lax = b[4] * dx + b[5] * dy
    lay = -b[5] * dx + b[4] * dy
    dx = bx - b[0]
    dy = by - b[1]
    lbx = b[4] * dx + b[5] * dy
    lby = -b[5] * dx + b[4] * dy
    hx = b[2]
    hy = b[3]
    # Liang-Barsky clip against the box: does the segment enter it?
    t0 = 0.0
    t1 = 1.0
    vx = lbx - lax
    vy = lby - lay
    hit = True
    for k in range(4):
        if k == 0:
            p = -vx
            q = lax + hx
        elif k == 1:
            p = vx
            q = hx - lax
        elif k == 2:
            p = -vy
            q = lay + hy
        else:
            p = vy
            q = hy - lay
        if p == 0.0:
            if q < 0.0:
                hit = False
                break
        else:
            r = q / p
            if p < 0.0:
                if r > t1:
                    hit = False
                    break
                if r > t0:
                    t0 = r
            else:
                if r < t0:
                    hit = False
                    break
                if r < t1:
                    t1 = r
    if hit:
        return 0.0
    # disjoint convex sets: the closest pair has a vertex of one of them
    best = _point_box_dist(lax, lay, hx, hy)
    d = _point_box_dist(lbx, lby, hx, hy)
    if d < best:
        best = d
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            d = _point_segment_dist(sx * hx, sy * hy, lax, lay, lbx, lby)
            if d < best:
                best = d
    return best


@nb.njit(cache=True, inline="always")
def _point_box_dist(x, y, hx, hy):
    qx = abs(x) - hx
    qy = abs(y) - hy
    ox = qx if qx > 0.0 else 0.0
    oy = qy if qy > 0.0 else 0.0
    return np.sqrt(ox * ox + oy * oy)


@nb.njit(cache=True)
def segment_free(ax, ay, bx, by, boxes, circles, radius, lo, hi):
    """Exact: a disk of ``radius`` swept from ``(ax, ay)`` to ``(bx, by)`` stays in bounds and
    touches no obstacle.

    The swept disk is a capsule, so the motion is free iff the segment's distance to every
    obstacle exceeds ``radius``. No sampling resolution: a wall of any thinness is caught.
    """
    if not (
        lo[0] + radius <= min(ax, bx)
        and max(ax, bx) <= hi[0] - radius
        and lo[1] + radius <= min(ay, by)
        and max(ay, by) <= hi[1] - radius
    ):
        return False
    for j in range(boxes.shape[0]):
        if _segment_box_dist(ax, ay, bx, by, boxes[j]) <= radius:
            return False
    for j in range(circles.shape[0]):
        c = circles[j]
        if _point_segment_dist(c[0], c[1], ax, ay, bx, by) - c[2] <= radius:
            return False
    return True


@nb.njit(cache=True)
def segments_free_nb(a, b, boxes, circles, radius, lo, hi):
    """:func:`segment_free` for ``a[i] -> b[i]``, both ``(N, 2)`` -> ``(N,)`` bool."""
    n = a.shape[0]
    out = np.empty(n, dtype=np.bool_)
    for i in range(n):
        out[i] = segment_free(a[i, 0], a[i, 1], b[i, 0], b[i, 1], boxes, circles, radius, lo, hi)
    return out


def sdf(scene: Scene2D, points: np.ndarray) -> np.ndarray:
    """Signed distance of ``points (..., 2)`` -> ``(...)`` (numba)."""
    p = np.ascontiguousarray(points, dtype=np.float64)
    shape = p.shape[:-1]
    return sdf_points_nb(p.reshape(-1, 2), scene.boxes, scene.circles).reshape(shape)
