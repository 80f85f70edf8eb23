"""Timed trajectories (robots/timing.py): the limits hold where a controller samples them, the
samples agree with their own derivatives, the timed path is checked, and the file keeps it."""

import numpy as np
import pytest

from cdmp.robots import Disk2D
from cdmp.robots.timing import (
    TimingConfig,
    TimingLimits,
    densify,
    stop_at_waypoints,
    time_parameterize,
)
from cdmp.types import Box2D


def _walk(n=40, d=7, seed=0):
    g = np.random.default_rng(seed)
    return np.cumsum(g.normal(size=(n, d)) * 0.08, axis=0)


def _derivative(a, t):
    return np.diff(a, axis=0) / np.diff(t)[:, None]


def test_limits_hold_and_the_samples_are_their_own_derivatives():
    path = _walk()
    lim = TimingLimits(np.full(7, 2.0), np.full(7, 8.0), np.full(7, 400.0))
    cfg = TimingConfig(dt=0.001)  # the written samples are the checked grid
    tt = time_parameterize(path, lim, cfg)
    assert tt.t[0] == 0 and np.all(np.diff(tt.t) > 0)
    np.testing.assert_array_equal(tt.q[0], path[0])
    np.testing.assert_array_equal(tt.q[-1], path[-1])
    assert not tt.qd[0].any() and not tt.qd[-1].any()  # at rest at both ends
    assert np.all(np.abs(tt.qd) <= lim.velocity * (1 + 1e-6))
    assert np.all(np.abs(tt.qdd) <= lim.acceleration * (1 + 1e-6))
    assert np.all(np.abs(_derivative(tt.qdd, tt.t)) <= lim.jerk * 1.001)
    # the velocities are the positions' derivative (a slow reference: finite differences)
    mid = 0.5 * (tt.qd[1:] + tt.qd[:-1])
    np.testing.assert_allclose(_derivative(tt.q, tt.t)[1:-1], mid[1:-1], atol=2e-3)
    # it passes through every waypoint (a spline through them)
    gap = np.linalg.norm(tt.q[:, None, :] - path[None], axis=2).min(axis=0)
    assert gap.max() < 0.01


def test_a_jerk_limit_slows_the_motion_by_the_cube_root():
    path = _walk(seed=1)
    fast = TimingLimits(np.full(7, 2.0), np.full(7, 8.0))
    free = time_parameterize(path, fast, TimingConfig(dt=0.001))
    jerk = np.abs(_derivative(free.qdd, free.t)).max()
    tight = TimingLimits(fast.velocity, fast.acceleration, np.full(7, jerk / 8))
    slow = time_parameterize(path, tight, TimingConfig(dt=0.001))
    assert slow.duration > free.duration * 1.5  # about 2x: (8)^(1/3)
    assert np.abs(_derivative(slow.qdd, slow.t)).max() <= jerk / 8 * 1.001


def test_a_slower_speed_scale_takes_longer():
    path = _walk(seed=2)
    lim = TimingLimits(np.full(7, 2.0), np.full(7, 8.0))
    full = time_parameterize(path, lim).duration
    half = time_parameterize(path, lim.scaled(0.5)).duration
    assert half == pytest.approx(2 * full, rel=0.05)
    with pytest.raises(ValueError, match="speed scale"):
        lim.scaled(0)


def test_a_spline_that_cuts_a_corner_is_densified_until_free():
    """An L-shaped plan along a box: a spline through its three waypoints swings out by
    ~0.1 into the box beside the first leg; densified along the polyline it hugs the plan
    and is free."""
    robot = Disk2D(radius=0.03)
    box = Box2D(center=(-0.4, -0.2), size=(0.5, 0.2), angle=0.0)
    checker = robot.bind([box])
    path = np.array([[-0.8, 0.0], [0.0, 0.0], [0.0, 0.8]])
    assert checker.motions_valid(path[:-1], path[1:]).all()  # the plan itself is free
    tt = time_parameterize(path, robot.timing_limits, TimingConfig(), checker)
    assert tt.collision_free is True and tt.densify_rounds >= 1 and tt.follows == "spline"
    assert checker.motions_valid(tt.q[:-1], tt.q[1:]).all()
    # not allowed to densify, the spline cuts into the box; the plan's own motions, from rest
    # to rest at each state, are what is left, and they are free
    spline = time_parameterize(path, robot.timing_limits, TimingConfig(densify_rounds=0))
    assert not checker.motions_valid(spline.q[:-1], spline.q[1:]).all()
    cut = time_parameterize(path, robot.timing_limits, TimingConfig(densify_rounds=0), checker)
    assert cut.collision_free is True and cut.follows == "waypoints"
    assert cut.duration > tt.duration
    for w in path:  # it passes through each state, at rest
        k = int(np.argmin(np.linalg.norm(cut.q - w, axis=1)))
        assert np.linalg.norm(cut.q[k] - w) < 1e-12 and not cut.qd[k].any()


def test_rest_to_rest_motions_keep_every_limit_and_their_own_derivatives():
    path = _walk(6, 7, seed=4)
    lim = TimingLimits(np.full(7, 2.0), np.full(7, 8.0), np.full(7, 300.0))
    t, q, qd, qdd = stop_at_waypoints(path, lim, 0.0005)
    assert np.all(np.abs(qd) <= lim.velocity * (1 + 1e-9))
    assert np.all(np.abs(qdd) <= lim.acceleration * (1 + 1e-9))
    assert np.all(np.abs(_derivative(qdd, t)) <= lim.jerk * 1.001)
    mid = 0.5 * (qd[1:] + qd[:-1])
    np.testing.assert_allclose(_derivative(q, t), mid, atol=1e-3)
    # every sample lies on a straight motion between two consecutive states
    for x in q[:: max(1, len(q) // 200)]:
        dist = []
        for a, b in zip(path[:-1], path[1:]):
            u = np.clip(np.dot(x - a, b - a) / np.dot(b - a, b - a), 0, 1)
            dist.append(np.linalg.norm(x - a - u * (b - a)))
        assert min(dist) < 1e-9


def test_densify_keeps_the_polyline():
    path = _walk(5, 2)
    d = densify(path, 4)
    assert len(d) == 17
    np.testing.assert_array_equal(d[::4], path)
    np.testing.assert_allclose(d[1], 0.75 * path[0] + 0.25 * path[1])


def test_a_plan_that_does_not_move_is_one_sample_at_rest():
    q = np.zeros((5, 2))
    tt = time_parameterize(q, Disk2D().timing_limits)
    assert tt.duration == 0 and len(tt.t) == 1 and not tt.qd.any()


def test_the_pandas_limits_come_from_its_description():
    from cdmp.robots.panda.kinematics import description
    from cdmp.robots.panda.robot import Panda

    for which in ("moveit", "legacy"):
        lim = Panda(description=which).timing_limits
        assert np.all(lim.velocity <= description(which).velocity)
        assert lim.jerk is not None and len(lim.acceleration) == 7
        # Franka's 2.175 / 2.61 rad/s: below both URDFs' (MoveIt's has 2.3925 / 2.871)
        np.testing.assert_allclose(lim.velocity[[0, 6]], [2.175, 2.61])


def test_timed_plans_survive_the_file(tmp_path):
    import json

    from cdmp.io import InputError, load_plans, save_plans
    from cdmp.types import PlanResult

    path = _walk(10, 2, seed=3) * 0.1
    tt = time_parameterize(path, Disk2D().timing_limits)
    save_plans(tmp_path / "p.json", "x", None, [("a", PlanResult(path, 0.1, timed=tt)),
                                                 ("b", PlanResult(None))])  # fmt: skip
    _, back = load_plans(tmp_path / "p.json")
    assert back["b"].timed is None
    got = back["a"].timed
    np.testing.assert_allclose(got.t, tt.t, atol=1e-6)
    np.testing.assert_allclose(got.qd, tt.qd, atol=1e-6)
    assert got.limits["velocity"] == [1.0, 1.0] and got.library.startswith("toppra")
    data = json.loads((tmp_path / "p.json").read_text())
    data["plans"][0]["timed"]["t"][3] = -1.0
    (tmp_path / "bad.json").write_text(json.dumps(data))
    with pytest.raises(InputError, match=r"timed\.t"):
        load_plans(tmp_path / "bad.json")


def test_when_toppra_finds_no_timing_the_waypoints_are_timed(monkeypatch):
    import cdmp.robots.timing as timing

    def fail(path, limits):
        raise RuntimeError("toppra found no feasible timing along the path")

    monkeypatch.setattr(timing, "_toppra", fail)
    path = _walk(8, 2, seed=5) * 0.1
    tt = time_parameterize(path, Disk2D().timing_limits)
    assert tt.follows == "waypoints" and tt.collision_free is None
    np.testing.assert_array_equal(tt.q[[0, -1]], path[[0, -1]])
