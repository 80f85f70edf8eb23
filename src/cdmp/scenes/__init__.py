"""Procedural problem generators, one registry dict: ``DOMAINS[name]`` -> a :class:`Domain`.

A domain knows its robot, how to sample problem ``i`` of seed ``s`` (a pure function of the
two, so shards can run anywhere), and how to pack its obstacles into fixed-size arrays for a
dataset shard.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from cdmp.robots.disk2d import Disk2D
from cdmp.scenes.nav2d import (
    DEFAULT_MIXTURE,
    LAYOUTS,
    MAX_OBSTACLES,
    MIXABLE,
    Nav2DConfig,
    problem_rng,
    sample_problem,
)
from cdmp.scenes.panda import PandaSceneConfig
from cdmp.types import Box2D, Circle, Cuboid, Cylinder, Problem, ProblemSet, Sphere

# the experts' work budget (RRT-Connect iterations): several times what solvable problems
# of both domains took, so that success does not hang on the clock
EXPERT_ITERATIONS = 20_000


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
        d = asdict(self.config)
        if d["layout"] == "clutter":  # added later: older datasets keep their fingerprints
            del d["layout"]
        if not d["mixture"]:  # the same
            del d["mixture"]
        else:
            d["mixture"] = list(d["mixture"])
        return d

    def expert_config(self):
        from cdmp.experts.ompl_planner import ExpertConfig

        # a little clearance makes labels that do not graze obstacles; a work budget, not the
        # clock, so that a shard is the same on any machine under any load: 300 fresh
        # problems needed at most 3,981 iterations (p99 2,277), an unsolvable one is redrawn
        return ExpertConfig(planner="rrt-connect", time_limit=0.1, clearance=0.01, n_states=65,
                            iterations=EXPERT_ITERATIONS)  # fmt: skip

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


@dataclass
class PandaDomain:
    """MπNets-style Panda scenes of one family (``panda-<family>``)."""

    config: PandaSceneConfig = field(default_factory=PandaSceneConfig)
    name: str = "panda-mixed"
    max_obstacles: int = 32
    n_states: int = 49  # T = 48 motions: divisible by every level's step (8, or 4 and 16)

    def robot(self):
        from cdmp.robots.panda.robot import Panda

        return Panda()

    def sample(self, seed: int, index: int, solvable=None, rng=None) -> Problem:
        from cdmp.scenes.panda import sample_problem as sample_panda

        rng = rng if rng is not None else problem_rng(seed, index)
        return sample_panda(self.config, rng, f"{self.name}-{seed}-{index:06d}", solvable)

    def problem_set(self, problems: list[Problem]) -> ProblemSet:
        return ProblemSet("panda", {}, problems, None)

    def config_dict(self) -> dict:
        return asdict(self.config)

    def expert_config(self):
        from cdmp.experts.ompl_planner import ExpertConfig

        # a 0.5 rad range: 2.7x the plans/s of OMPL's default range here, and shorter paths;
        # a work budget (80 fresh panda-mixed problems: at most 2,279 iterations when solved);
        # post-processed against the sampled test and certified once (1.5-1.8x the plans/s)
        return ExpertConfig(
            planner="rrt-connect",
            time_limit=2.0,
            clearance=0.01,
            n_states=self.n_states,
            range=0.5,
            iterations=EXPERT_ITERATIONS,
            certify_last=True,
        )

    # dataset packing: cuboids (P, 10) centre, size, quaternion; cylinders (P, 9) centre,
    # radius, height, quaternion; spheres (P, 4) centre, radius
    def pack(self, problems: list[Problem]) -> dict[str, np.ndarray]:
        n, m = len(problems), self.max_obstacles
        arrays = {
            "cuboids": np.zeros((n, m, 10)),
            "cylinders": np.zeros((n, m, 9)),
            "spheres": np.zeros((n, m, 4)),
        }
        counts = {k: np.zeros(n, dtype=np.int32) for k in arrays}
        for i, p in enumerate(problems):
            for o in p.obstacles:
                if isinstance(o, Cuboid):
                    k, row = "cuboids", (*o.center, *o.size, *o.quaternion)
                elif isinstance(o, Cylinder):
                    k, row = "cylinders", (*o.center, o.radius, o.height, *o.quaternion)
                else:
                    k, row = "spheres", (*o.center, o.radius)
                if counts[k][i] >= m:
                    raise ValueError(f"{p.id}: more than {m} {k} (max_obstacles)")
                arrays[k][i, counts[k][i]] = row
                counts[k][i] += 1
        arrays.update({f"n_{k}": v for k, v in counts.items()})
        return arrays

    @staticmethod
    def unpack(arrays: dict[str, np.ndarray]) -> list:
        t = lambda v: tuple(float(x) for x in v)  # noqa: E731
        obs: list = [
            Cuboid(t(c[:3]), t(c[3:6]), t(c[6:10]))
            for c in arrays["cuboids"][: int(arrays["n_cuboids"])]
        ]
        obs += [
            Cylinder(t(c[:3]), float(c[3]), float(c[4]), t(c[5:9]))
            for c in arrays["cylinders"][: int(arrays["n_cylinders"])]
        ]
        obs += [
            Sphere(t(c[:3]), float(c[3])) for c in arrays["spheres"][: int(arrays["n_spheres"])]
        ]
        return obs


@dataclass
class ArmDomain(PandaDomain):
    """Random primitive scenes for any arm (:mod:`cdmp.scenes.arm`): ``arm`` with the arm's
    files (:class:`cdmp.robots.arm.ArmFiles`)."""

    files: object = None
    scene: object = None
    name: str = "arm"

    def robot(self):
        from cdmp.robots.arm import Arm

        if self.files is None:
            from cdmp.io import InputError

            raise InputError(None, "the arm domain needs the arm's URDF (cdmp problems "
                             "--domain arm --robot-urdf FILE); cdmp generate does not make "
                             "expert data for other arms yet", field="--domain")  # fmt: skip
        return Arm(self.files)

    def sample(self, seed: int, index: int, solvable=None, rng=None) -> Problem:
        from cdmp.scenes.arm import ArmSceneConfig, sample_problem

        rng = rng if rng is not None else problem_rng(seed, index)
        return sample_problem(self.robot(), self.scene or ArmSceneConfig(), rng,
                              f"{self.name}-{seed}-{index:06d}", solvable)  # fmt: skip

    def problem_set(self, problems: list[Problem]) -> ProblemSet:
        return ProblemSet("arm", self.files.params(), problems, None)

    def config_dict(self) -> dict:
        from cdmp.scenes.arm import ArmSceneConfig

        return asdict(self.scene or ArmSceneConfig()) | {"robot_model": self.robot().model_id}


def _panda(family: str):
    return lambda: PandaDomain(PandaSceneConfig(family), name=f"panda-{family}")


def _nav2d(layout: str):
    return lambda: Nav2DDomain(Nav2DConfig(layout=layout), f"nav2d-{layout}", MAX_OBSTACLES)


def _nav2d_mix(name: str, mix: tuple[str, ...]):
    return lambda: Nav2DDomain(Nav2DConfig(layout="mixed", mixture=mix), name, MAX_OBSTACLES)


def _nav2d_without(left_out: str, world: tuple[str, ...] = DEFAULT_MIXTURE, prefix="mixed"):
    """The mixture of every layout of ``world`` but one (a leave-one-layout-out training
    world): ``nav2d-<prefix>-no-<left_out>``."""
    mix = tuple(k for k in world if k != left_out)
    return _nav2d_mix(f"nav2d-{prefix}-no-{left_out}", mix)


DOMAINS = {
    "nav2d": Nav2DDomain,
    **{f"nav2d-{k}": _nav2d(k) for k in LAYOUTS if k != "clutter"},
    **{f"nav2d-mixed-no-{k}": _nav2d_without(k) for k in DEFAULT_MIXTURE},
    "nav2d-world": _nav2d_mix("nav2d-world", MIXABLE),  # every layout, corridors too
    **{f"nav2d-world-no-{k}": _nav2d_without(k, MIXABLE, "world") for k in MIXABLE},
    **{f"panda-{f}": _panda(f) for f in ("tabletop", "cubby", "merged-cubby", "dresser", "mixed")},
    "arm": ArmDomain,
}


def make_domain(name: str, arm=None):
    """The domain ``name``; ``arm``: the files of the arm (:class:`cdmp.robots.arm.ArmFiles`)
    that the ``arm`` domain plans for."""
    if name == "arm":
        return ArmDomain(files=arm)
    if arm is not None:
        from cdmp.io import InputError

        raise InputError(None, f"the {name} domain has its own robot; --robot-urdf is for "
                         "--domain arm", field="--robot-urdf")  # fmt: skip
    if name not in DOMAINS:
        raise KeyError(f"unknown domain {name!r}; known: {', '.join(DOMAINS)}")
    return DOMAINS[name]()


__all__ = ["DOMAINS", "Nav2DConfig", "Nav2DDomain", "PandaDomain", "make_domain"]
