import numpy as np
import pytest

from cdmp.geometry import Scene2D, sdf_np
from cdmp.robots import Disk2D, make_robot, path_valid
from cdmp.types import Box2D
from tests.conftest import random_scene


def test_states_valid_matches_sdf_reference(rng):
    robot = Disk2D(0.03)
    for _ in range(5):
        obs = random_scene(rng)
        scene = Scene2D.from_obstacles(obs)
        q = rng.uniform(-1, 1, (5000, 2))
        ref = (sdf_np(scene, q) > 0.03) & np.all(np.abs(q) <= 1 - 0.03, axis=1)
        np.testing.assert_array_equal(robot.bind(obs).states_valid(q), ref)


def test_thin_wall_between_free_waypoints_is_caught():
    robot = Disk2D(0.01)
    wall = [Box2D((0.0, 0.0), (0.001, 1.0), 0.0)]  # 1 mm thick
    checker = robot.bind(wall)
    a, b = np.array([[-0.5, 0.0]]), np.array([[0.5, 0.0]])
    assert checker.states_valid(np.vstack([a, b])).all()
    assert not checker.motions_valid(a, b)[0]
    assert not path_valid(checker, np.vstack([a, b]))
    # going around it is fine
    assert path_valid(checker, np.array([[-0.5, 0.0], [-0.5, 0.7], [0.5, 0.7], [0.5, 0.0]]))


def test_exact_motion_check_matches_dense_sampling(rng):
    """The capsule test against a very fine sampled reference (resolution 2e-4)."""
    robot = Disk2D(0.03)
    disagreements = 0
    for _ in range(5):
        obs = random_scene(rng)
        scene = Scene2D.from_obstacles(obs)
        checker = robot.bind(obs)
        a = rng.uniform(-0.9, 0.9, (300, 2))
        b = a + rng.normal(0, 0.2, (300, 2))
        b = np.clip(b, -0.96, 0.96)
        exact = checker.motions_valid(a, b)
        for i in range(len(a)):
            n = int(np.linalg.norm(b[i] - a[i]) / 2e-4) + 2
            pts = a[i] + np.linspace(0, 1, n)[:, None] * (b[i] - a[i])
            dense = bool(np.all(sdf_np(scene, pts) > 0.03))
            # exact free => dense free, always (the exact test is never less strict)
            assert not (exact[i] and not dense)
            disagreements += int(dense != exact[i])
    # the only allowed disagreement: grazing contact thinner than the reference resolution
    assert disagreements <= 2


def test_within_limits_and_goal_error():
    robot = make_robot("disk2d", {"radius": 0.1}, np.array([[0, 0], [2, 1]]))
    q = np.array([[0.5, 0.5], [0.05, 0.5], [1.95, 0.5]])
    np.testing.assert_array_equal(robot.within_limits(q), [True, False, False])
    assert robot.goal_error(q[:1], np.array([0.5, 0.6]))[0] == pytest.approx(0.1)
    with pytest.raises(ValueError):
        make_robot("nope")
