"""The shared vocabulary: obstacles, problems, problem sets and plan results.

Shapes: a state is ``(D,)``, a trajectory ``(H, D)``, a batch of trajectories ``(B, H, D)``;
2D points ``(N, 2)``, 3D points ``(N, 3)``. Units are metres (or workspace units) and radians.
Quaternions are ``[w, x, y, z]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

# ---------------------------------------------------------------------------------------------
# Obstacles
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Box2D:
    """A rotated rectangle: ``center (2,)``, full side lengths ``size (2,)``, ``angle`` rad."""

    center: tuple[float, float]
    size: tuple[float, float]
    angle: float = 0.0
    type: str = field(default="box", init=False)


@dataclass(frozen=True)
class Circle:
    """A disk obstacle: ``center (2,)`` and ``radius``."""

    center: tuple[float, float]
    radius: float
    type: str = field(default="circle", init=False)


@dataclass(frozen=True)
class Cuboid:
    """A 3D box: ``center (3,)``, full side lengths ``size (3,)``, ``quaternion [w,x,y,z]``."""

    center: tuple[float, float, float]
    size: tuple[float, float, float]
    quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    type: str = field(default="cuboid", init=False)


@dataclass(frozen=True)
class Cylinder:
    """A 3D cylinder with its axis along local z: ``center (3,)``, ``radius``, ``height``."""

    center: tuple[float, float, float]
    radius: float
    height: float
    quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    type: str = field(default="cylinder", init=False)


@dataclass(frozen=True)
class Sphere:
    """A 3D ball: ``center (3,)`` and ``radius``."""

    center: tuple[float, float, float]
    radius: float
    type: str = field(default="sphere", init=False)


Obstacle = Box2D | Circle | Cuboid | Cylinder | Sphere

OBSTACLES_2D = ("box", "circle")
OBSTACLES_3D = ("cuboid", "cylinder", "sphere")


# ---------------------------------------------------------------------------------------------
# Problems
# ---------------------------------------------------------------------------------------------


@dataclass
class Problem:
    """One planning problem.

    Attributes:
        id: unique name inside its problem set.
        obstacles: the true scene geometry (used for scoring and, on request, for planning).
        start, goal: ``(D,)`` configurations.
        pointcloud: optional ``(N, 2|3)`` observation supplied by the user; a learned planner
            must use it instead of sampling its own.
        tags: free labels (scene family, difficulty).
    """

    id: str
    obstacles: list[Obstacle]
    start: np.ndarray
    goal: np.ndarray
    pointcloud: np.ndarray | None = None
    tags: list[str] = field(default_factory=list)


@dataclass
class ProblemSet:
    """A list of problems for one robot (``cdmp.problems/v1``).

    ``bounds`` is the ``(2, 2)`` workspace box ``[[xmin, ymin], [xmax, ymax]]`` for ``disk2d``;
    ``None`` for robots whose limits are their own.
    """

    robot: str
    robot_params: dict[str, Any]
    problems: list[Problem]
    bounds: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.problems)


# ---------------------------------------------------------------------------------------------
# Plans and scores
# ---------------------------------------------------------------------------------------------


@dataclass
class PlanResult:
    """What every planner returns. ``trajectory`` is ``(H, D)`` or ``None`` (no plan)."""

    trajectory: np.ndarray | None
    time_s: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def found(self) -> bool:
        return self.trajectory is not None


@dataclass
class PlanScore:
    """How one trajectory fares under SPEC.md's success definition."""

    valid: bool = True  # the problem itself is valid (start and goal free, within limits)
    success: bool = False
    collision_free: bool = False
    goal_reached: bool = False
    within_limits: bool = False
    starts_at_start: bool = False
    path_length: float | None = None
    reason: str = ""
