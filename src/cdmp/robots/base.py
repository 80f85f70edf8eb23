"""The Robot protocol: what planners, experts and the benchmark need of a robot."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from cdmp.types import Obstacle


@runtime_checkable
class SceneChecker(Protocol):
    """A robot bound to one scene: batched validity, fast enough to sit in a planner's loop."""

    def states_valid(self, q: np.ndarray) -> np.ndarray:
        """``q (N, D)`` -> ``(N,)`` bool: free of collision and within limits."""
        ...

    def motions_valid(self, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
        """Straight motions ``qa[i] -> qb[i]`` (both ``(N, D)``) -> ``(N,)`` bool."""
        ...


@runtime_checkable
class Robot(Protocol):
    name: str
    dof: int
    lower: np.ndarray  # (D,) configuration lower limits
    upper: np.ndarray  # (D,) configuration upper limits
    goal_tolerance: float

    def bind(self, obstacles: Sequence[Obstacle]) -> SceneChecker:
        """Pack a scene once; the checker answers validity queries against it."""
        ...

    def within_limits(self, q: np.ndarray) -> np.ndarray:
        """``q (N, D)`` -> ``(N,)`` bool."""
        ...

    def goal_error(self, q: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Distance of ``q (N, D)`` to ``goal (D,)`` in the units of ``goal_tolerance``."""
        ...


def scalar_fns(checker: SceneChecker, dof: int):
    """``(state_fn, motion_fn)`` for a planner's inner loop (an indexable state in, a bool
    out): the checker's own when it has them (compiled), else wrappers of its batched calls."""
    if hasattr(checker, "state_fn") and hasattr(checker, "motion_fn"):
        return checker.state_fn(), checker.motion_fn()

    def vec(s) -> np.ndarray:
        return np.array([[s[i] for i in range(dof)]], dtype=np.float64)

    def state_fn(s) -> bool:
        return bool(checker.states_valid(vec(s))[0])

    def motion_fn(s1, s2) -> bool:
        return bool(checker.motions_valid(vec(s1), vec(s2))[0])

    return state_fn, motion_fn


def path_valid(checker: SceneChecker, traj: np.ndarray) -> bool:
    """Every state of ``traj (H, D)`` and every motion between consecutive states is valid."""
    traj = np.asarray(traj, dtype=np.float64)
    if not checker.states_valid(traj).all():
        return False
    return len(traj) < 2 or bool(checker.motions_valid(traj[:-1], traj[1:]).all())
