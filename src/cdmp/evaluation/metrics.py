"""Scoring a trajectory by SPEC.md's success definition, against the true obstacles."""

from __future__ import annotations

import numpy as np

from cdmp.robots.base import Robot
from cdmp.types import PlanScore, Problem, path_length

__all__ = ["START_TOLERANCE", "path_length", "score_trajectory"]

START_TOLERANCE = 1e-3  # a plan must begin at the start (learned planners inpaint it)


def score_trajectory(
    robot: Robot, problem: Problem, traj: np.ndarray | None, checker=None
) -> PlanScore:
    """Success = starts at the start, ends within the goal tolerance, within limits, and every
    state and every straight motion between consecutive states (the motion from the true start
    to the first state included) is collision-free against the problem's true obstacles."""
    if traj is None:
        return PlanScore(reason="no plan")
    traj = np.asarray(traj, dtype=np.float64)
    if traj.ndim != 2 or traj.shape[1] != robot.dof or len(traj) < 1:
        return PlanScore(reason=f"bad trajectory shape {traj.shape}")
    if not np.all(np.isfinite(traj)):
        return PlanScore(reason="trajectory has NaN/inf")
    checker = checker or robot.bind(problem.obstacles)
    s = PlanScore()
    s.path_length = path_length(traj)
    s.starts_at_start = bool(np.max(np.abs(traj[0] - problem.start)) <= START_TOLERANCE)
    s.goal_reached = bool(robot.goal_error(traj[-1:], problem.goal)[0] <= robot.goal_tolerance)
    s.within_limits = bool(robot.within_limits(traj).all())
    full = np.concatenate([np.asarray(problem.start, float)[None], traj], axis=0)
    states_ok = checker.states_valid(full)
    motions_ok = checker.motions_valid(full[:-1], full[1:])
    s.collision_free = bool(states_ok.all() and motions_ok.all())
    s.success = s.starts_at_start and s.goal_reached and s.within_limits and s.collision_free
    if not s.success:
        why = []
        if not s.starts_at_start:
            why.append("does not start at the start")
        if not s.goal_reached:
            why.append("goal not reached")
        if not s.within_limits:
            why.append("leaves the limits")
        if not states_ok.all():
            why.append(f"{int((~states_ok).sum())} states in collision")
        if not motions_ok.all():
            why.append(f"{int((~motions_ok).sum())} motions in collision")
        s.reason = "; ".join(why)
    return s
