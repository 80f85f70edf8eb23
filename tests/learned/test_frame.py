"""Maps of other sizes (learned/frame.py): the map is a similarity (validity is the same in
both frames), the walls keep the disk inside the problem's bounds, and a disk too large for
what the planner learned is refused with a reason."""

import numpy as np
import pytest

from cdmp.io import InputError
from cdmp.learned.frame import RADIUS_SLACK, frame_for, into_frame, plan_back
from cdmp.robots import Disk2D
from cdmp.robots.base import path_valid
from cdmp.types import Box2D, Circle, Problem

TRAIN = (np.array([-1.0, -1.0]), np.array([1.0, 1.0]), 0.03)


def _corridor():
    """A 10 x 6 workspace, radius 0.15 (the foreign benchmark's units)."""
    robot = Disk2D(0.15, np.array([[0.0, 0.0], [10.0, 6.0]]), goal_tolerance=0.1)
    obstacles = [Box2D((5.0, 2.0), (0.2, 4.0), 0.0), Circle((7.5, 4.0), 0.6)]
    return robot, Problem("c", obstacles, np.array([1.0, 1.0]), np.array([9.0, 1.0]))


def test_the_same_frame_is_no_map():
    assert frame_for(Disk2D(0.03), *TRAIN) is None


def test_validity_is_the_same_in_both_frames():
    robot, p = _corridor()
    frame = frame_for(robot, *TRAIN)
    assert frame.scale == pytest.approx(0.2)
    mp, mrobot = into_frame(p, robot, frame, TRAIN[0], TRAIN[1])
    assert mrobot.radius == pytest.approx(0.03)
    g = np.random.default_rng(0)
    truth, mapped = robot.bind(p.obstacles), mrobot.bind(mp.obstacles)
    q = np.c_[g.uniform(-1, 11, 4000), g.uniform(-1, 7, 4000)]  # also outside the bounds
    np.testing.assert_array_equal(truth.states_valid(q), mapped.states_valid(frame.forward(q)))
    qa, qb = q[:2000], q[2000:]
    np.testing.assert_array_equal(
        truth.motions_valid(qa, qb),
        mapped.motions_valid(frame.forward(qa), frame.forward(qb)),
    )
    # a plan over the wall and back: valid in one frame exactly when in the other
    plan = np.array([[1.0, 1.0], [1.0, 5.0], [9.0, 5.0], [9.0, 1.0]])
    assert path_valid(truth, plan) == path_valid(mapped, frame.forward(plan))
    back = plan_back(frame, frame.forward(plan), p)
    np.testing.assert_allclose(back, plan, atol=1e-12)
    np.testing.assert_array_equal(back[[0, -1]], plan[[0, -1]])


def test_a_cloud_observation_is_mapped_with_its_walls():
    robot, p = _corridor()
    p.pointcloud = np.array([[5.0, 0.5], [5.0, 3.5]])
    frame = frame_for(robot, *TRAIN)
    mp, _ = into_frame(p, robot, frame, TRAIN[0], TRAIN[1])
    np.testing.assert_allclose(mp.pointcloud[:2], frame.forward(p.pointcloud))
    walls = mp.pointcloud[2:]  # the strips above and below the mapped 10 x 6 box
    assert len(walls) and np.all(np.abs(walls[:, 1]) >= 0.6 - 1e-9)


def test_a_disk_too_large_for_the_checkpoint_is_refused_with_the_reason():
    big = Disk2D(0.03 * RADIUS_SLACK * 1.1)
    with pytest.raises(InputError, match="robot_params.radius") as e:
        frame_for(big, *TRAIN)
    assert "of the workspace" in str(e.value)
    assert frame_for(Disk2D(0.03 * RADIUS_SLACK), *TRAIN) is not None  # at the edge: mapped
    assert frame_for(Disk2D(0.01), *TRAIN) is not None  # a smaller disk: planned as it is
