"""The planner protocol and registry: ``cdmp plan`` and ``cdmp bench`` know planners only
through this. A planner is anything with ``name`` and ``plan(problem, robot, rng)``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from cdmp.robots.base import Robot
from cdmp.types import PlanResult, Problem


@runtime_checkable
class Planner(Protocol):
    name: str

    def plan(self, problem: Problem, robot: Robot, rng: np.random.Generator) -> PlanResult:
        """Plan one problem. ``PlanResult.trajectory`` is ``(H, D)`` or ``None``."""
        ...


@dataclass(frozen=True)
class PlannerOptions:
    """What the command line can say to any planner; each planner takes what it needs."""

    time_limit: float = 1.0  # seconds, for classical planners
    checkpoint: str | None = None  # learned planners: a run folder; None = bundled
    device: str | None = None  # None: picked automatically


class OMPLPlanner:
    """A classical OMPL planner (shortcut + smoothed), as a benchmark planner."""

    def __init__(self, name: str, options: PlannerOptions):
        from cdmp.experts.ompl_planner import ExpertConfig

        self.name = name
        self.config = ExpertConfig(planner=name, time_limit=options.time_limit, n_states=None)
        self._experts: dict[int, object] = {}

    def plan(self, problem: Problem, robot: Robot, rng: np.random.Generator) -> PlanResult:
        from cdmp.experts.ompl_planner import OMPLExpert

        expert = self._experts.setdefault(id(robot), OMPLExpert(robot, self.config))
        traj, info = expert.plan(problem.obstacles, problem.start, problem.goal)
        return PlanResult(traj, info=info)


def _ompl_factory(name: str) -> Callable[[PlannerOptions], Planner]:
    return lambda options: OMPLPlanner(name, options)


# name -> factory(options) -> Planner. Later parts of cdmp add their planners here.
REGISTRY: dict[str, Callable[[PlannerOptions], Planner]] = {
    name: _ompl_factory(name)
    for name in (
        "rrt-connect",
        "rrt-star",
        "rrt",
        "bit-star",
        "prm",
        "informed-rrt-star",
        "kpiece",
        "fmt",
    )
}


def make_planner(name: str, options: PlannerOptions | None = None) -> Planner:
    options = options or PlannerOptions()
    if name in REGISTRY:
        return REGISTRY[name](options)
    if name.startswith("ompl:"):
        return OMPLPlanner(name, options)
    raise KeyError(f"unknown planner {name!r}; known: {', '.join(sorted(REGISTRY))}")
