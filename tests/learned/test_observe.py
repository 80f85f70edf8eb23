import numpy as np
from scipy.spatial import cKDTree

from cdmp.geometry.shapes3d import Scene3D, sdf_np
from cdmp.learned.observe import observe_points, observe_points_rows
from cdmp.robots.panda.bullet import random_primitives
from cdmp.robots.panda.kinematics import NEUTRAL
from cdmp.robots.panda.surface import robot_points
from cdmp.scenes import PandaDomain
from cdmp.types import Cuboid, Problem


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
