"""OMPL's planners (RRT-Connect, RRT*, BIT*, ...) as benchmark planners: the classical
baselines, and the expert that labels the data."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cdmp.experts.ompl_planner import ExpertConfig, OMPLExpert
from cdmp.planning import PlannerOptions
from cdmp.robots.base import Robot
from cdmp.types import PlanRecord, PlanResult, Problem


class OMPLPlanner:
    """A classical OMPL planner (shortcut + smoothed), as a benchmark planner."""

    def __init__(self, name: str, options: PlannerOptions):
        self.name = name
        self.config = ExpertConfig(planner=name, time_limit=options.time_limit, n_states=None)
        self._experts: dict[int, OMPLExpert] = {}

    def plan(self, problem: Problem, robot: Robot, rng: np.random.Generator) -> PlanResult:
        if id(robot) not in self._experts:
            cfg = self.config
            if cfg.range is None and getattr(robot, "planner_range", None):
                # the robot's own range for tree planners (the Panda: 0.5 rad, as its expert)
                cfg = replace(cfg, range=robot.planner_range)
            self._experts[id(robot)] = OMPLExpert(robot, cfg)
        expert = self._experts[id(robot)]
        rec = PlanRecord()
        with rec.stage("plan"):
            traj, info = expert.plan(problem.obstacles, problem.start, problem.goal)
        rec.error = info.pop("error", None) if traj is None else None
        rec.detail = info
        return PlanResult(traj, record=rec)
