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
    # learned diffusion planners (None: the checkpoint's own setting)
    candidates: int | None = None
    top_candidates: int | None = None
    sample_steps: int | None = None
    repair_rounds: int | None = None
    replan_rounds: int | None = None  # cascade: re-plan what repair leaves invalid
    attempts: int | None = None  # fresh draws while the plan fails the observation check
    collision_check: str = "observed"  # or "truth": repair against the true obstacles
    guidance: str | None = None  # cascade top level: None, "gt" or "noisy"
    observed_guidance: float | None = None  # cascade: the observation guide's weight (0: off)

    def checkpoint_for(self, *names: str) -> str | None:
        """``--checkpoint RUN`` (one learned planner) or ``--checkpoint a=RUN1,b=RUN2``;
        the first of ``names`` found wins."""
        if not self.checkpoint:
            return None
        if "=" not in self.checkpoint:
            return self.checkpoint
        pairs = dict(p.split("=", 1) for p in self.checkpoint.split(",") if "=" in p)
        for n in names:
            if n in pairs:
                return pairs[n]
        return None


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


def _diffusion(
    name: str,
    repair: bool,
    family: str = "cascade",
    check: str | None = None,
    guidance: str | None = None,
    edmp: bool = False,
    fallback: bool = False,
) -> Callable[[PlannerOptions], Planner]:
    """Learned diffusion planners share one sampler (``CascadePlanner``): the same candidates,
    batching and choice of the best candidate; they differ in checkpoint, repair, guidance."""

    def make(o: PlannerOptions) -> Planner:
        from cdmp.cascade.guidance import collision_guide, ensemble, guidance_factory
        from cdmp.cascade.planner import CascadePlanner  # torch loads only when asked for

        guide = None
        kind = guidance or (o.guidance if family == "cascade" else None)
        if kind:
            guide = guidance_factory(kind)
        if edmp:

            def guide(problem, cascade, radius, gen):
                clr, w, sm = ensemble(o.candidates or cascade.cfg.candidates)
                return collision_guide(problem, cascade, radius, clr, w, sm, iters=2)

        return CascadePlanner(
            name,
            o,
            repair,
            candidates=o.candidates,
            sample_steps=o.sample_steps,
            check=check or o.collision_check,
            repair_rounds=o.repair_rounds,
            replan_rounds=o.replan_rounds,
            attempts=o.attempts,
            fallback=fallback,
            family=family,
            guide=guide,
            top_candidates=o.top_candidates,
        )

    return make


def _mpinets(o: PlannerOptions) -> Planner:
    from cdmp.baselines.mpinets import MPiNetsPlanner

    return MPiNetsPlanner(o)


def _chomp(o: PlannerOptions) -> Planner:
    from cdmp.baselines.chomp import CHOMPPlanner

    return CHOMPPlanner()


REGISTRY.update(
    {
        "cascade": _diffusion("cascade", True),
        "cascade-norepair": _diffusion("cascade-norepair", False),
        # beyond the paper: what repair leaves invalid is re-planned by RRT-Connect locally
        "cascade-fallback": _diffusion("cascade-fallback", True, fallback=True),
        "cascade-gt": _diffusion("cascade-gt", True, guidance="gt"),
        "cascade-noisy": _diffusion("cascade-noisy", True, guidance="noisy"),
        "cascade-norepair-gt": _diffusion("cascade-norepair-gt", False, guidance="gt"),
        "cascade-norepair-noisy": _diffusion("cascade-norepair-noisy", False, guidance="noisy"),
        "diffuser": _diffusion("diffuser", False, family="diffuser"),
        "hdiffuser": _diffusion("hdiffuser", False, family="hdiffuser"),
        # EDMP uses the true geometry, for its guides and to pick the best sample
        "edmp": _diffusion("edmp", False, family="diffuser", check="truth", edmp=True),
        "mpinets": _mpinets,
        "chomp": _chomp,
    }
)


def make_planner(name: str, options: PlannerOptions | None = None) -> Planner:
    options = options or PlannerOptions()
    if name in REGISTRY:
        return REGISTRY[name](options)
    if name.startswith("ompl:"):
        return OMPLPlanner(name, options)
    raise KeyError(f"unknown planner {name!r}; known: {', '.join(sorted(REGISTRY))}")
