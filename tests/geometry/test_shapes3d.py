import numpy as np
import torch
from scipy.spatial import cKDTree

from cdmp.geometry.sampling3d import (
    observe_points,
    observe_points_rows,
    robot_points,
    scene_points,
)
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
from cdmp.types import Cuboid, Problem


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


def test_observation_is_labelled_and_on_surfaces():
    rng = np.random.default_rng(3)
    obs = [Cuboid((0.6, 0.0, 0.2), (0.2, 0.3, 0.4))]
    pts = observe_points(obs, NEUTRAL, rng, 512, 256, noise=0.0, dropout=0.3)
    assert pts.shape == (768, 4)
    assert (pts[:256, 3] == 0).all() and (pts[256:, 3] == 1).all()
    np.testing.assert_allclose(sdf_np(Scene3D.from_obstacles(obs), pts[256:, :3]), 0, atol=1e-9)


def test_batched_observation_matches_the_per_scene_one():
    """Same distribution as observe_points: points on each primitive in proportion to its
    area (told apart by each primitive's own SDF), robot points from the same surface set."""
    rng = np.random.default_rng(4)
    probs = [
        Problem(f"p{i}", random_primitives(rng, int(rng.integers(1, 7))), q, q)
        for i, q in enumerate(rng.uniform(-1, 1, (3, 7)) * 0.5 + NEUTRAL)
    ]
    arrays = PandaDomain().pack(probs)
    n_scene, n_robot = 6000, 300
    clouds = observe_points_rows(arrays, np.stack([p.start for p in probs]), rng, n_scene, n_robot)
    assert clouds.shape == (3, n_scene + n_robot, 4)
    for i, pr in enumerate(probs):
        ref = observe_points(pr.obstacles, pr.start, rng, n_scene, n_robot)
        assert (clouds[i, :n_robot, 3] == 0).all() and (clouds[i, n_robot:, 3] == 1).all()

        def shares(pts):
            own = np.stack([np.abs(sdf_np(Scene3D.from_obstacles([o]), pts)) for o in pr.obstacles])
            assert own.min(0).max() < 1e-9  # every point on some primitive's surface
            return np.bincount(own.argmin(0), minlength=len(pr.obstacles)) / len(pts)

        np.testing.assert_allclose(
            shares(clouds[i, n_robot:, :3]), shares(ref[n_robot:, :3]), atol=0.03
        )
        # robot points: all from the fixed surface set at this configuration
        every = robot_points(pr.start, 4096, np.random.default_rng(0))
        d = cKDTree(every).query(clouds[i, :n_robot, :3])[0]
        assert d.max() < 1e-9
