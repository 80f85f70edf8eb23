"""How a collision model agrees with the truth it stands in for: the exact collision of the
description's meshes (FCL, :mod:`cdmp.robots.meshes`) with the scene's primitives, and of the
robot's checked link pairs with each other. ``legacy`` is measured against pybullet's hulls
of its meshes, as it was fitted to them."""

from __future__ import annotations

import time

import numpy as np

from cdmp.robots.panda.bullet import MeshChecker, random_primitives
from cdmp.robots.panda.kinematics import DEFAULT_DESCRIPTION
from cdmp.robots.panda.robot import Panda

KEYS = ("configs", "env_hits", "env_missed", "env_extra", "self_hits", "self_missed",
        "self_extra")  # fmt: skip


def sample_configs(robot, mc, rng, n: int, near: float) -> np.ndarray:
    """``n`` configurations uniform in the limits, or with ``near > 0`` only those whose
    meshes come within ``near`` of an obstacle, either side of its surface (rejection
    sampling). ``mc``: pybullet's hulls (:class:`MeshChecker`, an independent judge of
    closeness) for the Panda, the exact meshes (:class:`~cdmp.robots.meshes.MeshCollision`,
    ``env_distance(q)``) for another arm."""
    exact = not isinstance(mc, MeshChecker)
    out: list[np.ndarray] = []
    while len(out) < n:
        q = rng.uniform(robot.lower, robot.upper, (max(n, 64), robot.dof))
        if near <= 0:
            out += list(q)
            continue
        if exact:
            out += [x for x in q if mc.env_distance(x) <= near]
        else:
            out += [x for x in q if abs(mc.env_distance(x, near)) <= near]
    return np.array(out[:n])


def compare(
    n_configs: int,
    n_scenes: int,
    seed: int,
    near: float = 0.0,
    which: str = DEFAULT_DESCRIPTION,
    checkers: dict | None = None,
    margin: float = 0.0,
    progress=None,
) -> dict:
    """Collision models against the truth on configurations in random scenes of 20 primitives
    (see :func:`sample_configs`). ``checkers``: ``{name: Panda}`` (default: the
    description's robot as cdmp builds it). -> ``{name: counts}`` when ``checkers`` is given,
    else the counts: ``missed`` (the truth collides, the model says free: must be 0),
    ``extra`` (the truth is free, the model says colliding), for the scene and for
    self-collision separately; ``hits``: the truth's collisions; ``us_per_config``: the
    model's time per configuration (batched, this thread)."""
    rng = np.random.default_rng(seed)
    single = checkers is None
    arm = not isinstance(which, str)  # another arm (cdmp.robots.description.ArmFiles)
    if checkers is None:
        if arm:
            from cdmp.robots.arm import Arm

            checkers = {"model": Arm(which)}
        else:
            checkers = {"model": Panda(description=which)}
    first = next(iter(checkers.values()))
    checked = set(first.model.description.self_pairs)
    out = {k: dict.fromkeys(KEYS, 0) | {"seconds": 0.0} for k in checkers}
    exact = None
    if which != "legacy":
        from cdmp.robots.meshes import MeshCollision

        exact = MeshCollision(first.model.description)
    mc = exact if arm else MeshChecker(which=which)  # judges what is near contact
    per = max(1, n_configs // n_scenes)
    for _ in range(n_scenes):
        obs = random_primitives(rng)
        mc.set_scene(obs)
        q = sample_configs(first, mc, rng, per, near)
        if exact is not None:
            exact.set_scene(obs)
            truth_env = np.array([exact.env_collides(x) for x in q])
            truth_self = np.array([exact.self_collides(x) for x in q])
        else:
            truth_env = np.array([mc.env_distance(x, 0.0) <= 0.0 for x in q])
            truth_self = np.array([bool(mc.self_pairs(x) & checked) for x in q])
        for name, robot in checkers.items():
            env = robot.bind(obs, self_collision=False).with_margin(margin)
            alone = robot.bind([]).with_margin(margin)
            t0 = time.perf_counter()
            env_free, self_free = env.states_valid(q), alone.states_valid(q)
            c = out[name]
            c["seconds"] += time.perf_counter() - t0
            c["configs"] += per
            c["env_hits"] += int(truth_env.sum())
            c["env_missed"] += int((truth_env & env_free).sum())
            c["env_extra"] += int((~truth_env & ~env_free).sum())
            c["self_hits"] += int(truth_self.sum())
            c["self_missed"] += int((truth_self & self_free).sum())
            c["self_extra"] += int((~truth_self & ~self_free).sum())
        if progress:
            progress(per)
    if not arm:
        mc.close()
    for c in out.values():
        c["us_per_config"] = 1e6 * c.pop("seconds") / max(1, c["configs"])
    return out["model"] if single else out


def rates(c: dict) -> dict:
    """Counts of :func:`compare` -> shares: missed of the truth's collisions, extra of the
    truth's free configurations."""
    n = c["configs"]
    return {
        "env_missed": c["env_missed"] / max(1, c["env_hits"]),
        "env_extra": c["env_extra"] / max(1, n - c["env_hits"]),
        "self_missed": c["self_missed"] / max(1, c["self_hits"]),
        "self_extra": c["self_extra"] / max(1, n - c["self_hits"]),
    }
