"""The planner registry: ``cdmp plan`` and ``cdmp bench`` know planners only through this.
A planner is anything with ``name`` and ``plan(problem, robot, rng)``
(:class:`cdmp.planning.Planner`). This is the one module that imports the planners; each is
imported only when asked for (torch loads with the first learned one)."""

from __future__ import annotations

from collections.abc import Callable

from cdmp.planning import Planner, PlannerOptions

__all__ = ["REGISTRY", "Planner", "PlannerOptions", "make_planner"]

OMPL_PLANNERS = ("rrt-connect", "rrt-star", "rrt", "bit-star", "prm", "informed-rrt-star",
                 "kpiece", "lbkpiece", "fmt")  # fmt: skip


def _ompl(name: str) -> Callable[[PlannerOptions], Planner]:
    def make(o: PlannerOptions) -> Planner:
        from cdmp.baselines.ompl import OMPLPlanner

        return OMPLPlanner(name, o)

    return make


def _diffusion(name: str, **variant) -> Callable[[PlannerOptions], Planner]:
    """Learned diffusion planners share one sampler (``CascadePlanner``): the same candidates,
    batching and choice of the best candidate; they differ in checkpoint, repair, guidance."""

    def make(o: PlannerOptions) -> Planner:
        from cdmp.cascade.planner import CascadePlanner, CascadeVariant

        return CascadePlanner(name, CascadeVariant(**variant), o)

    return make


def _mpinets(o: PlannerOptions) -> Planner:
    from cdmp.baselines.mpinets import MPiNetsPlanner

    return MPiNetsPlanner(o)


def _chomp(o: PlannerOptions) -> Planner:
    from cdmp.baselines.chomp import CHOMPPlanner

    return CHOMPPlanner()


# name -> factory(options) -> Planner
REGISTRY: dict[str, Callable[[PlannerOptions], Planner]] = {n: _ompl(n) for n in OMPL_PLANNERS}
REGISTRY.update(
    {
        "cascade": _diffusion("cascade"),
        "cascade-norepair": _diffusion("cascade-norepair", repair=False),
        # beyond the paper: refined where no candidate passes the check, then what repair
        # leaves invalid is re-planned by RRT-Connect locally; the plan shortcut
        "cascade-fallback": _diffusion(
            "cascade-fallback", fallback=True, refine=True, refine_valid=False, shortcut=True
        ),
        # beyond the paper: every candidate refined by a short trajectory optimisation
        # against the observation's distance field before the best is chosen; the plan
        # that passes shortcut
        "cascade-opt": _diffusion("cascade-opt", refine=True, shortcut=True),
        # the paper's Table III: no guide at all (the observation's, on by default for
        # images, off too), the true geometry's, or that with strong noise
        "cascade-unguided": _diffusion("cascade-unguided", guidance="none"),
        "cascade-norepair-unguided": _diffusion(
            "cascade-norepair-unguided", repair=False, guidance="none"
        ),
        "cascade-gt": _diffusion("cascade-gt", guidance="gt"),
        "cascade-noisy": _diffusion("cascade-noisy", guidance="noisy"),
        "cascade-norepair-gt": _diffusion("cascade-norepair-gt", repair=False, guidance="gt"),
        "cascade-norepair-noisy": _diffusion(
            "cascade-norepair-noisy", repair=False, guidance="noisy"
        ),
        "diffuser": _diffusion("diffuser", family="diffuser", repair=False),
        "hdiffuser": _diffusion("hdiffuser", family="hdiffuser", repair=False),
        # EDMP uses the true geometry, for its guides and to pick the best sample
        "edmp": _diffusion(
            "edmp", family="diffuser", repair=False, check="truth", guidance="edmp"
        ),  # fmt: skip
        "mpinets": _mpinets,
        "chomp": _chomp,
    }
)


def make_planner(name: str, options: PlannerOptions | None = None) -> Planner:
    options = options or PlannerOptions()
    if name in REGISTRY:
        return REGISTRY[name](options)
    if name.startswith("ompl:"):
        from cdmp.experts.ompl_planner import is_planner_name

        if not is_planner_name(name):
            raise KeyError(f"unknown planner {name!r}: OMPL has no geometric planner "
                           f"{name[5:]!r} (e.g. ompl:RRTConnect, ompl:LBKPIECE1)")  # fmt: skip
        return _ompl(name)(options)
    raise KeyError(f"unknown planner {name!r}; known: {', '.join(sorted(REGISTRY))}")
