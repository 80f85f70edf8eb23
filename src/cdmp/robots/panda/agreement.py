"""How the sphere model agrees with the truth it stands in for: pybullet's distance between
the description's collision meshes (their convex hulls, as pybullet collides them) and the
scene's primitives, and between the robot's own links."""

from __future__ import annotations

import numpy as np

from cdmp.robots.panda.bullet import MeshChecker, random_primitives
from cdmp.robots.panda.kinematics import DEFAULT_DESCRIPTION
from cdmp.robots.panda.robot import Panda

KEYS = ("configs", "env_hits", "env_missed", "env_extra", "self_hits", "self_missed",
        "self_extra")  # fmt: skip


def compare(
    n_configs: int,
    n_scenes: int,
    seed: int,
    near: float = 0.0,
    which: str = DEFAULT_DESCRIPTION,
    margin: float = 0.0,
    progress=None,
) -> dict:
    """The sphere model (inflated by ``margin``) against the meshes on configurations in
    random scenes of 20 primitives: uniform in the limits, or with ``near > 0`` only those
    whose meshes come within ``near`` of an obstacle (either side of its surface; rejection
    sampling). -> counts: ``missed`` (meshes collide, spheres say free: must be 0),
    ``extra`` (meshes free, spheres say colliding), for the scene and for self-collision
    (the link pairs the description checks) separately; ``hits``: mesh collisions."""
    rng = np.random.default_rng(seed)
    robot = Panda(description=which)
    checked = set(robot.model.description.self_pairs)
    out = dict.fromkeys(KEYS, 0)
    mc = MeshChecker(which=which)
    per = max(1, n_configs // n_scenes)
    for _ in range(n_scenes):
        obs = random_primitives(rng)
        mc.set_scene(obs)
        env = robot.bind(obs, self_collision=False).with_margin(margin)
        alone = robot.bind([]).with_margin(margin)
        qs = []
        while len(qs) < per:
            q = rng.uniform(robot.lower, robot.upper, (max(per, 64), robot.dof))
            if near <= 0:
                qs += list(q)
                continue
            for x in q:
                if abs(mc.env_distance(x, near)) <= near:
                    qs.append(x)
        q = np.array(qs[:per])
        self_free, env_free = alone.states_valid(q), env.states_valid(q)
        for i in range(per):
            mesh_env = mc.env_distance(q[i], 0.0) <= 0.0
            mesh_self = bool(mc.self_pairs(q[i]) & checked)
            out["env_hits"] += mesh_env
            out["env_missed"] += mesh_env and env_free[i]
            out["env_extra"] += (not mesh_env) and not env_free[i]
            out["self_hits"] += mesh_self
            out["self_missed"] += mesh_self and self_free[i]
            out["self_extra"] += (not mesh_self) and not self_free[i]
        out["configs"] += per
        if progress:
            progress(per)
    mc.close()
    return {k: int(v) for k, v in out.items()}


def rates(c: dict) -> dict:
    """Counts of :func:`compare` -> shares: missed of the mesh collisions, extra of the free."""
    n = c["configs"]
    return {
        "env_missed": c["env_missed"] / max(1, c["env_hits"]),
        "env_extra": c["env_extra"] / max(1, n - c["env_hits"]),
        "self_missed": c["self_missed"] / max(1, c["self_hits"]),
        "self_extra": c["self_extra"] / max(1, n - c["self_hits"]),
    }
