"""The Franka Panda behind the ``Robot`` protocol."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cdmp.geometry.shapes3d import Scene3D
from cdmp.robots.panda.collision import PandaModel, motions_valid_nb, states_valid_nb
from cdmp.types import Obstacle

MOTION_RESOLUTION = 0.02  # rad, max joint step between checked states of a motion


@dataclass(frozen=True)
class PandaChecker:
    """The Panda bound to one scene."""

    model: PandaModel
    scene: Scene3D
    margin: float = 0.0
    resolution: float = MOTION_RESOLUTION
    self_collision: bool = True

    def _args(self):
        m, s = self.model, self.scene
        prs, start = (
            (m.pairs, m.pairs_start)
            if self.self_collision
            else (m.pairs[:0], m.pairs_start[:1] * 0)
        )
        robot = (m.origin, m.parent, m.joint, m.s_link, m.s_local, m.link_ball, prs, start)
        scene = (s.cuboids, s.cylinders, s.spheres, s.balls)
        return (*robot, *scene, m.lower, m.upper, self.margin)

    def states_valid(self, q: np.ndarray) -> np.ndarray:
        q = np.ascontiguousarray(q, dtype=np.float64).reshape(-1, 7)
        return states_valid_nb(q, *self._args())

    def motions_valid(self, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
        qa = np.ascontiguousarray(qa, dtype=np.float64).reshape(-1, 7)
        qb = np.ascontiguousarray(qb, dtype=np.float64).reshape(-1, 7)
        return motions_valid_nb(qa, qb, self.resolution, *self._args())

    def with_margin(self, margin: float) -> PandaChecker:
        return PandaChecker(
            self.model, self.scene, self.margin + margin, self.resolution, self.self_collision
        )

    def state_fn(self):
        args = self._args()
        q = np.empty((1, 7))

        def fn(s) -> bool:
            for i in range(7):
                q[0, i] = s[i]
            return bool(states_valid_nb(q, *args)[0])

        return fn

    def motion_fn(self):
        args, res = self._args(), self.resolution
        qa, qb = np.empty((1, 7)), np.empty((1, 7))

        def fn(s1, s2) -> bool:
            for i in range(7):
                qa[0, i] = s1[i]
                qb[0, i] = s2[i]
            return bool(motions_valid_nb(qa, qb, res, *args)[0])

        return fn


class Panda:
    """7 joint angles; the standard joint limits; the fitted sphere model; fingers open."""

    name = "panda"
    dof = 7

    def __init__(self, goal_tolerance: float = 0.01, resolution: float = MOTION_RESOLUTION):
        self.model = PandaModel()
        self.lower = self.model.lower.copy()
        self.upper = self.model.upper.copy()
        self.bounds = np.stack([self.lower, self.upper])
        self.goal_tolerance = goal_tolerance
        self.resolution = resolution

    def bind(
        self, obstacles: Sequence[Obstacle] | Scene3D, self_collision: bool = True
    ) -> PandaChecker:
        scene = obstacles if isinstance(obstacles, Scene3D) else Scene3D.from_obstacles(obstacles)
        return PandaChecker(self.model, scene, 0.0, self.resolution, self_collision)

    def within_limits(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64).reshape(-1, 7)
        return np.all((q >= self.lower) & (q <= self.upper), axis=1)

    def goal_error(self, q: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Largest joint error (rad)."""
        return np.abs(np.asarray(q, float).reshape(-1, 7) - goal).max(axis=1)
