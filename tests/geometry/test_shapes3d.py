import numpy as np
import torch
from scipy.spatial import cKDTree

from cdmp.geometry.sampling3d import scene_points
from cdmp.geometry.shapes3d import (
    Scene3D,
    bounding_spheres,
    obstacle_sdf,
    pack_rows,
    sdf_np,
    sdf_torch,
    sdf_torch_rows,
)
from cdmp.robots.panda.bullet import random_primitives
from cdmp.robots.panda.kinematics import NEUTRAL
from cdmp.scenes import PandaDomain
from cdmp.types import Problem


def test_sdf_numba_torch_numpy_agree():
    rng = np.random.default_rng(0)
    obs = random_primitives(rng, 12)
    scene = Scene3D.from_obstacles(obs)
    p = rng.uniform(-1, 1.2, (2000, 3))
    ref = sdf_np(scene, p)
    nb = np.array(
        [
            min(
                obstacle_sdf(k, scene.cuboids, scene.cylinders, scene.spheres, *x)
                for k in range(12)
            )
            for x in p
        ]
    )
    np.testing.assert_allclose(nb, ref, atol=1e-12)
    # the torch version keeps sqrt differentiable with a 1e-12 under the root: 1e-6 m off
    np.testing.assert_allclose(sdf_torch(scene, torch.as_tensor(p)).numpy(), ref, atol=2e-6)
    ball = bounding_spheres(scene.cuboids, scene.cylinders, scene.spheres)
    inside = np.linalg.norm(p[:, None] - ball[None, :, :3], axis=-1) <= ball[None, :, 3]
    assert (ref >= 0)[~inside.any(axis=1)].all()  # nothing outside every bounding ball is inside


def test_sdf_against_dense_surface_points():
    rng = np.random.default_rng(1)
    obs = random_primitives(rng, 6)
    surf = scene_points(obs, 200000, rng)
    np.testing.assert_allclose(sdf_np(Scene3D.from_obstacles(obs), surf), 0, atol=1e-9)
    p = rng.uniform(-1, 1.2, (300, 3))
    d = sdf_np(Scene3D.from_obstacles(obs), p)
    near = cKDTree(surf).query(p)[0]
    out = d > 0
    np.testing.assert_allclose(d[out], near[out], atol=0.02)  # sampled surface: a coarse bound


def test_row_sdf_matches_each_rows_scene():
    rng = np.random.default_rng(2)
    probs = [
        Problem(f"p{i}", random_primitives(rng, int(rng.integers(1, 9))), NEUTRAL, NEUTRAL)
        for i in range(4)
    ]
    arrays = PandaDomain().pack(probs)
    keys = ("cuboids", "n_cuboids", "cylinders", "n_cylinders", "spheres", "n_spheres")
    packed = pack_rows(*(arrays[k] for k in keys))
    p = rng.uniform(-1, 1, (4, 50, 3))
    got = sdf_torch_rows(torch.tensor(p, dtype=torch.float32), packed).numpy()
    for i, pr in enumerate(probs):
        np.testing.assert_allclose(
            got[i], sdf_np(Scene3D.from_obstacles(pr.obstacles), p[i]), atol=1e-4
        )
        back = PandaDomain.unpack({k: v[i] for k, v in arrays.items()})
        assert len(back) == len(pr.obstacles)
