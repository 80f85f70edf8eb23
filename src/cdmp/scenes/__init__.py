"""Procedural problem generators, one registry dict: ``DOMAINS[name]`` -> a :class:`Domain`.

A domain knows its robot, how to sample problem ``i`` of seed ``s`` (a pure function of the
two, so shards can run anywhere), and how to pack its obstacles into fixed-size arrays for a
dataset shard.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from cdmp.robots.disk2d import Disk2D
from cdmp.scenes.nav2d import Nav2DConfig, problem_rng, sample_problem
from cdmp.types import Box2D, Circle, Problem, ProblemSet


@dataclass
class Nav2DDomain:
    config: Nav2DConfig = field(default_factory=Nav2DConfig)
    name: str = "nav2d"
    max_obstacles: int = 16

    def robot(self) -> Disk2D:
        return Disk2D(self.config.radius, self.config.bounds)

    def sample(self, seed: int, index: int, solvable=None, rng=None) -> Problem:
        rng = rng if rng is not None else problem_rng(seed, index)
        return sample_problem(self.config, rng, f"{self.name}-{seed}-{index:06d}", solvable)

    def problem_set(self, problems: list[Problem]) -> ProblemSet:
        return ProblemSet("disk2d", {"radius": self.config.radius}, problems, self.config.bounds)

    def config_dict(self) -> dict:
        return asdict(self.config)

    # dataset packing: boxes (P, 5) cx, cy, sx, sy, angle; circles (P, 3) cx, cy, r
    def pack(self, problems: list[Problem]) -> dict[str, np.ndarray]:
        n, m = len(problems), self.max_obstacles
        boxes = np.zeros((n, m, 5))
        circles = np.zeros((n, m, 3))
        nb = np.zeros(n, dtype=np.int32)
        nc = np.zeros(n, dtype=np.int32)
        for i, p in enumerate(problems):
            for o in p.obstacles:
                if isinstance(o, Box2D):
                    boxes[i, nb[i]] = (*o.center, *o.size, o.angle)
                    nb[i] += 1
                else:
                    circles[i, nc[i]] = (*o.center, o.radius)
                    nc[i] += 1
        return {"boxes": boxes, "n_boxes": nb, "circles": circles, "n_circles": nc}

    @staticmethod
    def unpack(arrays: dict[str, np.ndarray]) -> list:
        """One problem's packed arrays (``boxes (P, 5)``, ``n_boxes``, ...) -> obstacles."""
        obs = [
            Box2D((float(b[0]), float(b[1])), (float(b[2]), float(b[3])), float(b[4]))
            for b in arrays["boxes"][: int(arrays["n_boxes"])]
        ]
        obs += [
            Circle((float(c[0]), float(c[1])), float(c[2]))
            for c in arrays["circles"][: int(arrays["n_circles"])]
        ]
        return obs


DOMAINS = {"nav2d": Nav2DDomain}


def make_domain(name: str):
    if name not in DOMAINS:
        raise KeyError(f"unknown domain {name!r}; known: {', '.join(DOMAINS)}")
    return DOMAINS[name]()


__all__ = ["DOMAINS", "Nav2DConfig", "Nav2DDomain", "make_domain"]
