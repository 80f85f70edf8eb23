"""How the sphere model agrees with pybullet's meshes (the truth it stands in for)."""

from __future__ import annotations

import numpy as np

from cdmp.robots.panda.bullet import MeshChecker, random_primitives
from cdmp.robots.panda.robot import Panda


def compare(n_configs: int, n_scenes: int, seed: int) -> dict:
    """The sphere model against pybullet's meshes on random configurations in random scenes.
    -> counts: ``missed`` (meshes collide, spheres say free: must be 0), ``extra`` (meshes
    free, spheres say colliding), for the scene and for self-collision separately."""
    rng = np.random.default_rng(seed)
    robot = Panda()
    out = dict(
        configs=0, env_hits=0, env_missed=0, env_extra=0, self_hits=0, self_missed=0, self_extra=0
    )
    mc = MeshChecker()
    par = robot.model.parent
    adjacent = {(min(a, int(par[a])), max(a, int(par[a]))) for a in range(len(par)) if par[a] >= 0}
    per = max(1, n_configs // n_scenes)
    for _ in range(n_scenes):
        obs = random_primitives(rng)
        mc.set_scene(obs)
        q = rng.uniform(robot.lower, robot.upper, (per, 7))
        self_free = robot.bind([]).states_valid(q)
        env_free = robot.bind(obs, self_collision=False).states_valid(q)
        for i in range(per):
            mesh_env = mc.env_collision(q[i])
            mesh_self = bool(mc.self_pairs(q[i]) - adjacent)
            out["env_hits"] += mesh_env
            out["env_missed"] += mesh_env and env_free[i]
            out["env_extra"] += (not mesh_env) and not env_free[i]
            out["self_hits"] += mesh_self
            out["self_missed"] += mesh_self and self_free[i]
            out["self_extra"] += (not mesh_self) and not self_free[i]
        out["configs"] += per
    mc.close()
    return out
