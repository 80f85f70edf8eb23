"""Problems for any arm (``cdmp problems --domain arm --robot-urdf FILE``): random
primitive scenes scaled to the arm's reach, with a start and a goal that the exact check
calls free and that no straight motion joins.

The procedural Panda families (:mod:`cdmp.scenes.panda`) place tables, shelves and grasps
for the Panda's hand; these scenes assume nothing about the arm but its reach: cuboids,
cylinders and spheres anywhere around it except over its base. A problem is a pure function
of (seed, index, config, the arm's files).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cdmp.types import Cuboid, Cylinder, Obstacle, Problem, Sphere


@dataclass(frozen=True)
class ArmSceneConfig:
    """``obstacles`` primitives per scene, within ``reach_share`` of the arm's reach and
    outside ``base_share`` of it horizontally; sizes as shares of the reach."""

    obstacles: int = 8
    reach_share: float = 0.9
    base_share: float = 0.25
    size: tuple[float, float] = (0.05, 0.3)
    tries: int = 200  # draws of a start or goal before the scene is drawn again
    scenes: int = 200  # scenes drawn before the arm is said to have no problem to offer


def arm_scene(rng: np.random.Generator, reach: float, cfg: ArmSceneConfig) -> list[Obstacle]:
    """``cfg.obstacles`` random primitives around an arm of ``reach`` (m)."""
    out: list[Obstacle] = []
    r = cfg.reach_share * reach
    lo, hi = cfg.size[0] * reach, cfg.size[1] * reach
    while len(out) < cfg.obstacles:
        c = rng.uniform([-r, -r, -0.1 * r], [r, r, r])
        if np.linalg.norm(c[:2]) < cfg.base_share * reach or np.linalg.norm(c) > r:
            continue
        quat = tuple(float(x) for x in rng.normal(size=4))
        k = len(out) % 3
        if k == 0:
            out.append(Cuboid(tuple(c.tolist()), tuple(rng.uniform(lo, hi, 3).tolist()), quat))
        elif k == 1:
            out.append(Cylinder(tuple(c.tolist()), float(rng.uniform(lo, hi) / 2),
                                float(rng.uniform(lo, hi)), quat))  # fmt: skip
        else:
            out.append(Sphere(tuple(c.tolist()), float(rng.uniform(lo, hi) / 2)))
    return out


def sample_problem(robot, cfg: ArmSceneConfig, rng: np.random.Generator, pid: str,
                   solvable=None) -> Problem:  # fmt: skip
    """One problem for ``robot`` (an :class:`~cdmp.robots.arm.Arm`): a scene, then a start
    and a goal drawn uniformly in the joint limits until the exact check calls both free and
    the straight motion between them collides; ``solvable(problem)`` (optional) may reject
    it, and the scene is drawn again (at most ``cfg.scenes`` times: then a ``ValueError``
    that says why)."""
    reach = robot.model.max_extent
    for _ in range(cfg.scenes):
        obs = arm_scene(rng, reach, cfg)
        chk = robot.bind(obs)
        ends = []
        for _ in range(cfg.tries):
            q = rng.uniform(robot.lower, robot.upper, (16, robot.dof))
            ends += list(q[chk.states_valid(q)])
            if len(ends) >= 2:
                break
        if len(ends) < 2:
            continue
        start, goal = ends[0], ends[1]
        if chk.motions_valid(start[None], goal[None])[0]:
            continue  # a straight line solves it: not a planning problem
        p = Problem(pid, obs, start, goal, None, ["arm"])
        if solvable is None or solvable(p):
            return p
    raise ValueError(
        f"{pid}: no solvable problem with a free start and goal in {cfg.scenes} scenes; is "
        "the arm in self-collision in most of its limits (an SRDF names the pairs never to "
        "check)?"
    )
