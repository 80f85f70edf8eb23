"""The shared vocabulary: obstacles, problems, problem sets and plan results.

Shapes: a state is ``(D,)``, a trajectory ``(H, D)``, a batch of trajectories ``(B, H, D)``;
2D points ``(N, 2)``, 3D points ``(N, 3)``. Units are metres (or workspace units) and radians.
Quaternions are ``[w, x, y, z]``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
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
class PlanRecord:
    """What a planner reports about one plan, beside the trajectory (``cdmp.plans/v1``:
    ``record``). Counts are ``None`` where the planner has no such thing.

    Attributes:
        candidates: dense plans sampled per draw (the best under the planner's check is kept).
        violations: states the planner's own check flags on the chosen candidate, before
            repair; ``violations_after``: after repair and re-planning (0: the planner
            believes its plan valid).
        attempts: draws made (a fresh batch while the plan fails the check).
        repair_rounds, repaired_windows: rounds of lowest-level repair, windows re-sampled.
        replanned_windows, replaced_windows: windows the whole cascade re-planned, and those
            it spliced in.
        fallback: the classical fallback's outcome, ``"segments"``, ``"whole"``,
            ``"failed"``, or ``None`` when it did not run.
        out_of_time: the first step the time budget (``--time-limit``) cut short
            (``"attempts"``, ``"refine"``, ``"repair"``, ``"replan"``, ``"fallback"``,
            ``"rollout"``, ``"optimise"``), or ``None``: the plan returned is the best found
            by then.
        steps: rollout steps (a policy) or iterations (an optimiser).
        error: why there is no plan, when there is none.
        stages: seconds spent per stage, in the order they ran: ``load`` (a checkpoint, first
            plan only), ``observe``, ``encode``,
            ``check`` (building the check, scoring candidates), ``sample-L{k}`` (level k's
            sampler, top first), ``screen``, ``repair``, ``replan``, ``fallback`` for the
            diffusion planners; ``rollout``, ``optimise`` or ``plan`` for the others.
        detail: what only this planner reports (e.g. OMPL's own timings).
    """

    candidates: int | None = None
    violations: int | None = None
    violations_after: int | None = None
    attempts: int | None = None
    repair_rounds: int = 0
    repaired_windows: int = 0
    replanned_windows: int = 0
    replaced_windows: int = 0
    fallback: str | None = None
    out_of_time: str | None = None
    steps: int | None = None
    error: str | None = None
    stages: dict[str, float] = field(default_factory=dict)
    detail: dict[str, Any] = field(default_factory=dict)

    @contextlib.contextmanager
    def stage(self, name: str):
        """``with record.stage("repair"): ...`` adds the block's wall time to that stage."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.stages[name] = self.stages.get(name, 0.0) + time.perf_counter() - t0

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any] | None) -> PlanRecord:
        """Reads :meth:`to_dict`'s output; unknown keys (a newer writer's) go to ``detail``."""
        d = dict(d or {})
        names = {f.name for f in dataclasses.fields(PlanRecord)}
        extra = {k: d.pop(k) for k in list(d) if k not in names}
        rec = PlanRecord(**d)
        rec.detail.update(extra)
        return rec


@dataclass
class TimedTrajectory:
    """A plan with times (``cdmp.robots.timing``): ``t (T,)`` seconds from 0, and at each
    time the positions ``q (T, D)``, velocities ``qd (T, D)`` and accelerations ``qdd (T, D)``;
    at rest at both ends. ``limits``: the limits it keeps (``TimingLimits.to_dict``);
    ``collision_free``: checked along the timed path (None: not checked); ``library``: what
    timed it; ``densify_rounds``: how often the waypoints were doubled to keep it free;
    ``stretch``: the uniform slow-down applied after the time-optimal timing (>= 1);
    ``follows``: ``"spline"`` (through the states) or ``"waypoints"`` (the plan's own straight
    motions, at rest at every state: when no spline stayed clear)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    limits: dict[str, Any] = field(default_factory=dict)
    collision_free: bool | None = None
    library: str = ""
    densify_rounds: int = 0
    stretch: float = 1.0
    follows: str = "spline"  # or "waypoints": the plan's own motions, at rest at each state

    @property
    def duration(self) -> float:
        return float(self.t[-1]) if len(self.t) else 0.0

    def to_dict(self, decimals: int = 6) -> dict[str, Any]:
        r = lambda a: np.round(np.asarray(a, dtype=np.float64), decimals).tolist()  # noqa: E731
        return {
            "duration_s": round(self.duration, decimals),
            "t": r(self.t),
            "positions": np.asarray(self.q, dtype=np.float64).tolist(),  # the ends exact
            "velocities": r(self.qd),
            "accelerations": r(self.qdd),
            "limits": self.limits,
            "collision_free": self.collision_free,
            "library": self.library,
            "densify_rounds": self.densify_rounds,
            "stretch": round(self.stretch, decimals),
            "follows": self.follows,
        }


@dataclass
class PlanResult:
    """What every planner returns. ``trajectory`` is ``(H, D)`` or ``None`` (no plan);
    ``timed``: the same plan with times, when asked for (``cdmp plan --timed``)."""

    trajectory: np.ndarray | None
    time_s: float = 0.0
    record: PlanRecord = field(default_factory=PlanRecord)
    timed: TimedTrajectory | None = None

    @property
    def found(self) -> bool:
        return self.trajectory is not None


def path_length(traj: np.ndarray) -> float:
    """Sum of L2 distances between consecutive states of ``traj (H, D)`` (C-space)."""
    traj = np.asarray(traj, dtype=np.float64)
    return float(np.linalg.norm(np.diff(traj, axis=0), axis=1).sum()) if len(traj) > 1 else 0.0


def path_lengths(trajs: np.ndarray) -> np.ndarray:
    """:func:`path_length` of each plan of ``trajs (N, H, D)`` -> ``(N,)``."""
    trajs = np.asarray(trajs, dtype=np.float64)
    return np.linalg.norm(np.diff(trajs, axis=1), axis=2).sum(axis=1)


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
