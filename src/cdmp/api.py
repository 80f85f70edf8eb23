"""cdmp from Python: load a planner once, then plan from arrays.

    import numpy as np
    import cdmp

    planner = cdmp.load_planner("cascade", robot="disk2d")       # the bundled checkpoint
    plan = planner.plan([-0.8, -0.8], [0.8, 0.7], obstacles=[cdmp.Circle((0.0, 0.0), 0.3)])
    plan.trajectory, plan.success, plan.record.stages

A planner is built from a name (any of ``cdmp bench``'s) and a robot; ``checkpoint`` names a
run folder instead of the bundled one, ``sampling`` overrides its sampling settings. A plan
takes the true obstacles (scored against them) or only what the robot sees: a point cloud,
or, for the disk, a top-down occupancy image over the robot's bounds. ``plan_many`` plans
several problems in one call.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from cdmp.types import Obstacle, PlanRecord, Problem, TimedTrajectory


@dataclass
class Plan:
    """One plan. ``trajectory (H, D)`` or None; ``success``: SPEC's success against the true
    obstacles (None when only an observation was given); ``valid_observed``: what the
    planner's own check says (True when it believes the plan valid); ``record``: what it
    did and the time of each stage; ``time_s``: the wall time of the call (timing
    excluded); ``timed``: the plan with times under the robot's limits, when asked for
    (checked along its timed path against the obstacles, when given)."""

    trajectory: np.ndarray | None
    success: bool | None
    valid_observed: bool
    record: PlanRecord
    time_s: float
    reason: str = ""
    timed: TimedTrajectory | None = None


class PlannerHandle:
    """A planner bound to a robot; build it with :func:`load_planner`."""

    def __init__(self, planner, robot, seed: int = 0):
        self.planner, self.robot = planner, robot
        self._calls = 0
        self.seed = seed
        if hasattr(planner, "prepare"):
            planner.prepare(robot)

    def _problem(self, start, goal, obstacles, pointcloud, image, pid: str) -> Problem:
        start = np.asarray(start, dtype=np.float64).reshape(-1)
        goal = np.asarray(goal, dtype=np.float64).reshape(-1)
        if start.shape != (self.robot.dof,) or goal.shape != (self.robot.dof,):
            raise ValueError(f"start and goal must have {self.robot.dof} values each")
        if image is not None:
            if self.robot.name != "disk2d":
                raise ValueError("an image observation is for the 2D disk robot")
            img = np.asarray(image, dtype=np.float64)
            rows, cols = np.nonzero(img >= 0.5)
            lo, hi = self.robot.bounds
            px = (hi - lo) / np.array(img.shape[::-1])
            # the occupied pixels' centres: rasterised back to the same pixels
            pointcloud = np.c_[lo[0] + (cols + 0.5) * px[0], hi[1] - (rows + 0.5) * px[1]]
        cloud = None if pointcloud is None else np.asarray(pointcloud, dtype=np.float64)
        if obstacles is None and cloud is None:
            raise ValueError("give the obstacles, a point cloud or an image")
        if obstacles is None and not hasattr(self.planner, "prepare"):
            raise ValueError(f"{self.planner.name} plans against obstacles, not observations")
        return Problem(pid, list(obstacles or []), start, goal, cloud)

    def plan(
        self,
        start: Sequence[float],
        goal: Sequence[float],
        obstacles: Sequence[Obstacle] | None = None,
        pointcloud: np.ndarray | None = None,
        image: np.ndarray | None = None,
        timed: bool = False,
    ) -> Plan:
        """One plan from ``start, goal (D,)`` and the obstacles (the truth) and/or what the
        robot sees: ``pointcloud (N, 2|3|4)`` or ``image (S, S)`` (disk2d, row 0 at the
        top, covering the robot's bounds). ``timed``: also time it under the robot's
        limits (:func:`cdmp.robots.timing.time_parameterize`)."""
        p = self._problem(start, goal, obstacles, pointcloud, image, f"api-{self._calls}")
        return self._run([p], timed)[0]

    def plan_many(self, problems: Iterable[dict], timed: bool = False) -> list[Plan]:
        """Several plans in one call: each item holds :meth:`plan`'s keyword arguments
        (start, goal, obstacles, pointcloud, image)."""
        ps = [
            self._problem(
                d["start"],
                d["goal"],
                d.get("obstacles"),
                d.get("pointcloud"),
                d.get("image"),
                f"api-{self._calls + i}",
            )  # fmt: skip
            for i, d in enumerate(problems)
        ]
        return self._run(ps, timed)

    def _run(self, problems: list[Problem], timed: bool = False) -> list[Plan]:
        import time

        from cdmp.evaluation.metrics import score_trajectory

        out = []
        for p in problems:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, self._calls]))
            self._calls += 1
            t0 = time.perf_counter()
            r = self.planner.plan(p, self.robot, rng)
            dt = time.perf_counter() - t0
            rec = r.record
            believed = r.trajectory is not None and (
                rec.violations_after is None or rec.violations_after == 0
            )
            success, reason = None, ""
            if p.obstacles or p.pointcloud is None:
                s = score_trajectory(self.robot, p, r.trajectory)
                success, reason = s.success, s.reason
            tt = None
            if timed and r.trajectory is not None:
                from cdmp.robots.timing import time_parameterize

                checker = self.robot.bind(p.obstacles) if p.obstacles else None
                tt = time_parameterize(r.trajectory, self.robot.timing_limits, checker=checker)
            out.append(Plan(r.trajectory, success, bool(believed), rec, dt, reason, tt))
        return out


def load_planner(
    name: str,
    robot: str = "disk2d",
    robot_params: dict | None = None,
    checkpoint: str | None = None,
    sampling: dict | None = None,
    time_limit: float = 1.0,
    seed: int = 0,
) -> PlannerHandle:
    """A planner by name (``cascade``, ``rrt-connect``, ... as ``cdmp bench`` knows them) for
    ``robot`` (``disk2d`` or ``panda``; ``robot_params`` as in a problem file), warmed once:
    the checkpoint is loaded (and checked against the robot) here, not on the first plan."""
    from cdmp.planners import make_planner
    from cdmp.planning import PlannerOptions
    from cdmp.robots import make_robot

    options = PlannerOptions(time_limit=time_limit, checkpoint=checkpoint, sampling=sampling or {})
    bot = make_robot(robot, robot_params or {}, None)
    return PlannerHandle(make_planner(name, options), bot, seed)
