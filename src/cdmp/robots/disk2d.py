"""``disk2d``: a disk of fixed radius translating in a 2D workspace box."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cdmp.geometry.shapes2d import (
    Scene2D,
    point_free,
    points_free_nb,
    sdf,
    segment_free,
    segments_free_nb,
)
from cdmp.types import Obstacle


@dataclass
class Disk2DChecker:
    """A disk robot bound to one packed scene."""

    scene: Scene2D
    radius: float
    lower: np.ndarray
    upper: np.ndarray

    def states_valid(self, q: np.ndarray) -> np.ndarray:
        q = np.ascontiguousarray(q, dtype=np.float64).reshape(-1, 2)
        return points_free_nb(
            q, self.scene.boxes, self.scene.circles, self.radius, self.lower, self.upper
        )

    def motions_valid(self, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
        """Exact: the swept disk (a capsule) against every obstacle, no sampling resolution."""
        qa = np.ascontiguousarray(qa, dtype=np.float64).reshape(-1, 2)
        qb = np.ascontiguousarray(qb, dtype=np.float64).reshape(-1, 2)
        return segments_free_nb(
            qa, qb, self.scene.boxes, self.scene.circles, self.radius, self.lower, self.upper
        )

    def with_margin(self, margin: float) -> Disk2DChecker:
        """The same scene for a disk ``margin`` larger (experts keep a little clearance)."""
        return Disk2DChecker(self.scene, self.radius + margin, self.lower, self.upper)

    def state_fn(self):
        """A scalar callable ``state -> bool`` for a planner's inner loop (indexable state)."""
        b, c, r, lo, hi = self.scene.boxes, self.scene.circles, self.radius, self.lower, self.upper
        return lambda s: point_free(s[0], s[1], b, c, r, lo, hi)

    def motion_fn(self):
        """A scalar callable ``(s1, s2) -> bool``: the exact swept-disk test."""
        b, c, r, lo, hi = self.scene.boxes, self.scene.circles, self.radius, self.lower, self.upper
        return lambda s1, s2: segment_free(s1[0], s1[1], s2[0], s2[1], b, c, r, lo, hi)

    def clearance(self, q: np.ndarray) -> np.ndarray:
        """Signed distance of the disk's rim to the nearest obstacle, ``q (N, 2)`` -> ``(N,)``."""
        return sdf(self.scene, np.asarray(q, dtype=np.float64).reshape(-1, 2)) - self.radius


class Disk2D:
    """State ``[x, y]``; the disk must stay inside ``bounds`` and off every obstacle."""

    name = "disk2d"
    dof = 2

    def __init__(
        self,
        radius: float = 0.03,
        bounds: np.ndarray | None = None,
        goal_tolerance: float = 0.02,
        max_speed: float = 1.0,
        max_acceleration: float = 2.0,
    ):
        """``max_speed`` (units/s) and ``max_acceleration`` (units/s²) per axis: the limits
        a timed plan keeps (``robot_params``)."""
        if not np.isfinite(radius) or radius < 0:
            raise ValueError(f"radius must be a finite number >= 0, got {radius}")
        for name, v in (("max_speed", max_speed), ("max_acceleration", max_acceleration)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v}")
        self.max_speed, self.max_acceleration = float(max_speed), float(max_acceleration)
        self.radius = float(radius)
        b = np.array([[-1.0, -1.0], [1.0, 1.0]]) if bounds is None else np.asarray(bounds, float)
        self.bounds = b
        self.lower = b[0].copy()
        self.upper = b[1].copy()
        self.goal_tolerance = goal_tolerance

    def bind(self, obstacles: Sequence[Obstacle] | Scene2D) -> Disk2DChecker:
        scene = obstacles if isinstance(obstacles, Scene2D) else Scene2D.from_obstacles(obstacles)
        return Disk2DChecker(scene, self.radius, self.lower, self.upper)

    @property
    def timing_limits(self):
        from cdmp.robots.timing import TimingLimits

        return TimingLimits(
            np.full(2, self.max_speed), np.full(2, self.max_acceleration), None,
            "robot_params max_speed, max_acceleration",
        )  # fmt: skip

    def within_limits(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64).reshape(-1, 2)
        r = self.radius
        return np.all((q >= self.lower + r) & (q <= self.upper - r), axis=1)

    def goal_error(self, q: np.ndarray, goal: np.ndarray) -> np.ndarray:
        return np.linalg.norm(np.asarray(q, float).reshape(-1, 2) - goal, axis=1)
