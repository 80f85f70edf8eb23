"""``nav2d``: a disk among rotated boxes and circles in ``[-1, 1]^2``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cdmp.geometry.shapes2d import Scene2D, segments_free_nb
from cdmp.robots.disk2d import Disk2D
from cdmp.types import Box2D, Circle, Problem, ProblemSet


@dataclass(frozen=True)
class Nav2DConfig:
    """Ranges of the ``nav2d`` generator (defaults: the project's 2D benchmark)."""

    radius: float = 0.03
    min_obstacles: int = 4
    max_obstacles: int = 16
    min_size: float = 0.08  # box side / circle diameter
    max_size: float = 0.5
    circle_fraction: float = 0.5
    min_start_goal_distance: float = 1.0
    blocked_fraction: float = 0.9  # share of problems that must have the straight line blocked
    endpoint_clearance: float = 0.01  # free space around start and goal, beyond the radius
    max_tries: int = 2000

    def __post_init__(self):
        if not 0 < self.min_obstacles <= self.max_obstacles:
            raise ValueError("need 0 < min_obstacles <= max_obstacles")
        if not 0 < self.min_size <= self.max_size:
            raise ValueError("need 0 < min_size <= max_size")
        if not 0 <= self.blocked_fraction <= 1:
            raise ValueError("blocked_fraction must be in [0, 1]")

    @property
    def bounds(self) -> np.ndarray:
        return np.array([[-1.0, -1.0], [1.0, 1.0]])


def _obstacles(cfg: Nav2DConfig, rng: np.random.Generator):
    n = int(rng.integers(cfg.min_obstacles, cfg.max_obstacles + 1))
    obs = []
    for _ in range(n):
        center = tuple(rng.uniform(-0.9, 0.9, size=2).tolist())
        if rng.random() < cfg.circle_fraction:
            obs.append(Circle(center, float(rng.uniform(cfg.min_size, cfg.max_size) / 2)))
        else:
            size = tuple(rng.uniform(cfg.min_size, cfg.max_size, size=2).tolist())
            obs.append(Box2D(center, size, float(rng.uniform(0, np.pi))))
    return obs


def sample_problem(cfg: Nav2DConfig, rng: np.random.Generator, pid: str, solvable=None) -> Problem:
    """One problem from ``rng``; ``solvable(problem) -> bool`` (e.g. an expert) may veto it.

    Whether this problem must have its straight line blocked is drawn first, so the share of
    blocked problems is ``blocked_fraction`` whatever the vetoes.
    """
    robot = Disk2D(cfg.radius, cfg.bounds)
    want_blocked = rng.random() < cfg.blocked_fraction
    for _ in range(cfg.max_tries):
        obs = _obstacles(cfg, rng)
        scene = Scene2D.from_obstacles(obs)
        checker = robot.bind(scene).with_margin(cfg.endpoint_clearance)
        cand = rng.uniform(-1 + cfg.radius, 1 - cfg.radius, size=(64, 2))
        free = cand[checker.states_valid(cand)]
        if len(free) < 2:
            continue
        start = free[0]
        far = free[np.linalg.norm(free - start, axis=1) >= cfg.min_start_goal_distance]
        if not len(far):
            continue
        if want_blocked:
            line_free = segments_free_nb(
                np.repeat(start[None], len(far), 0),
                far,
                scene.boxes,
                scene.circles,
                cfg.radius,
                robot.lower,
                robot.upper,
            )
            far = far[~line_free]
            if not len(far):
                continue
        problem = Problem(pid, obs, start.copy(), far[0].copy(), tags=["nav2d"])
        if solvable is None or solvable(problem):
            return problem
    raise RuntimeError(f"nav2d: no problem found in {cfg.max_tries} tries; loosen the config")


def problem_rng(seed: int, index: int) -> np.random.Generator:
    """Problem ``index`` of seed ``seed`` is a pure function of the two (shards run anywhere)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))


def make_problem_set(
    num: int,
    seed: int,
    cfg: Nav2DConfig | None = None,
    solvable=None,
    start_index: int = 0,
    progress=None,
) -> ProblemSet:
    cfg = cfg or Nav2DConfig()
    probs = []
    for i in range(start_index, start_index + num):
        probs.append(sample_problem(cfg, problem_rng(seed, i), f"nav2d-{seed}-{i:06d}", solvable))
        if progress is not None:
            progress(1)
    return ProblemSet("disk2d", {"radius": cfg.radius}, probs, cfg.bounds)
