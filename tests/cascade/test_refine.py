"""Refinement (``cascade-opt``): the distance fields against exact distances, and the
optimiser against the true geometry on plans that graze."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from cdmp.cascade.refine import DistanceField, RefineConfig, refine
from cdmp.geometry import Scene2D
from cdmp.geometry.shapes2d import sdf
from cdmp.learned.observe import observe_image
from cdmp.robots import make_robot
from cdmp.types import Circle, Cuboid, Problem

BOUNDS = np.array([[-1.0, -1.0], [1.0, 1.0]])


def test_image_field_follows_the_true_signed_distance():
    p = Problem("f", [Circle((0.2, -0.1), 0.3)], np.zeros(2), np.ones(2))
    f = DistanceField.from_image(observe_image(p, BOUNDS, 64), BOUNDS)
    q = np.random.default_rng(0).uniform(-0.95, 0.95, (500, 2))
    got = f(torch.as_tensor(q, dtype=torch.float32)).numpy()
    truth = sdf(Scene2D.from_obstacles(p.obstacles), q)
    assert np.abs(got - truth).max() < 1.5 * 2.0 / 64  # within a pixel or so


def test_point_field_is_the_distance_to_the_points_within_a_cell():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.5, 0.5, (400, 3)) * [1, 1, 0.1]  # a thin slab of points
    f = DistanceField.from_points(pts, h=0.02)
    q = rng.uniform(-0.6, 0.6, (4000, 3))
    got = f(torch.as_tensor(q, dtype=torch.float32)).numpy()
    exact, _ = cKDTree(pts).query(q)
    inside = np.all((q >= pts.min(0) - 0.2) & (q <= pts.max(0) + 0.2), axis=1)
    assert 0.2 < inside.mean() < 0.9
    err = (got - exact)[inside]
    assert np.abs(err).max() < 2 * 0.02 * np.sqrt(3) and np.abs(err).mean() < 0.01
    assert (got[~inside] <= exact[~inside] + 0.02).all()  # beyond the grid: the border's value


def test_signed_point_field_is_negative_inside_what_the_points_enclose():
    """A thick box, a floor slab that leaves the grid and a board thinner than a cell, seen as
    the check's even surface grid: against the true signed distance, the field's sign is
    right outside wherever the truth is more than 3 cm from the surface, and inside the box
    deeper than 3 cells (its inside begins 2 cells in); the slab and the board are too thin
    to have an inside (unsigned there, never negative outside)."""
    from cdmp.geometry.sampling3d import surface_grid
    from cdmp.geometry.shapes3d import Scene3D, sdf_np

    box = Cuboid((0.5, 0.1, 0.3), (0.3, 0.4, 0.25), (0.96, 0.0, 0.0, 0.28))
    floor = Cuboid((0.0, 0.0, -0.05), (4.0, 4.0, 0.02))
    board = Cuboid((-0.4, 0.2, 0.4), (0.3, 0.012, 0.5))
    obstacles = [box, floor, board]
    pts = surface_grid(obstacles, 0.02)
    within = np.array([[-1.0, -1.0, -0.5], [1.0, 1.0, 1.0]])
    f = DistanceField.from_points(pts, within=within, signed=True)
    unsigned = DistanceField.from_points(pts, within=within)
    assert f.signed and not unsigned.signed
    q = np.random.default_rng(3).uniform([-0.8, -0.6, -0.2], [0.8, 0.6, 0.8], (30000, 3))
    got = f(torch.as_tensor(q, dtype=torch.float32)).numpy()
    truth = sdf_np(Scene3D.from_obstacles(obstacles), q)
    in_box = sdf_np(Scene3D.from_obstacles([box]), q) < -0.06
    assert in_box.sum() > 50 and (got[in_box] < 0).all()
    outside = truth > 0.03
    assert (got[outside] > 0).all()
    np.testing.assert_array_equal(f.values.abs().numpy(), unsigned.values.numpy())
    assert np.abs(got - truth)[in_box | outside].max() < 2 * 0.02 * np.sqrt(3)


def test_refine_moves_a_grazing_2d_plan_clear_and_keeps_its_ends():
    robot = make_robot("disk2d", {"radius": 0.05})
    obstacles = [Circle((0.0, 0.03), 0.2)]
    p = Problem("g", obstacles, np.array([-0.8, 0.0]), np.array([0.8, 0.0]))
    img = observe_image(p, robot.bounds, 64)
    line = np.linspace(p.start, p.goal, 33)
    line[1:-1, 1] -= 0.21 * np.sin(np.linspace(0, np.pi, 33))[1:-1]  # grazes from below
    checker = robot.bind(obstacles)
    assert not checker.motions_valid(line[:-1], line[1:]).all()
    out = refine(line[None], DistanceField.from_image(img, robot.bounds), robot)[0]
    np.testing.assert_array_equal(out[[0, -1]], line[[0, -1]])
    assert checker.states_valid(out).all() and checker.motions_valid(out[:-1], out[1:]).all()


@pytest.mark.parametrize("iterations", [0, 30])
def test_panda_refine_keeps_the_ends_and_the_limits(iterations):
    robot = make_robot("panda")
    rng = np.random.default_rng(2)
    a, b = rng.uniform(robot.lower, robot.upper, (2, 7))
    traj = np.linspace(a, b, 17)
    traj[1:-1] += rng.normal(0, 0.05, traj[1:-1].shape)
    box = Cuboid((0.5, 0.0, 0.4), (0.2, 0.2, 0.2))
    from cdmp.learned.observe import observe_points

    cloud = observe_points([box], a, rng, 1024, 0)[:, :3]
    out = refine(traj[None], DistanceField.from_points(cloud), robot, RefineConfig(iterations))
    np.testing.assert_array_equal(out[0, [0, -1]], traj[[0, -1]])
    assert robot.within_limits(out[0]).all()
    if iterations == 0:
        np.testing.assert_allclose(out[0], traj)
    else:  # smoother: the largest second difference falls
        acc = lambda t: np.abs(np.diff(t, 2, axis=0)).max()  # noqa: E731
        assert acc(out[0]) < acc(traj)


def test_cascade_opt_refines_every_candidate_and_keeps_none_worse():
    import cdmp

    wall = [cdmp.Box2D((0.0, 0.0), (0.1, 1.2), 0.0)]
    # no time budget: on a busy machine a 1 s budget may pass before refinement starts
    plain = cdmp.load_planner("cascade-norepair", robot="disk2d", seed=3, time_limit=math.inf)
    opt = cdmp.load_planner("cascade-opt", robot="disk2d", seed=3, time_limit=math.inf,
                            sampling={"repair_rounds": 0})  # fmt: skip
    a = plain.plan([-0.7, 0.0], [0.7, 0.0], obstacles=wall)
    b = opt.plan([-0.7, 0.0], [0.7, 0.0], obstacles=wall)
    assert "refine" in b.record.stages and "refine" not in a.record.stages
    assert b.record.violations <= a.record.violations  # the same draw, refined or kept


def test_the_fallback_refines_first_only_where_its_sampling_says_so():
    """``fallback_refine``: with it (nav2d's default) cascade-fallback refines candidates
    that all fail before falling back; without it (the bundled Panda checkpoint) it goes to
    the fallback at once. A bad value is refused."""
    import pytest

    import cdmp
    from cdmp.cascade.model import SamplingConfig

    # a U open away from the start, one candidate: its plan fails the check
    trap = [cdmp.Box2D((0.3, 0.0), (0.05, 0.8), 0.0), cdmp.Box2D((0.1, 0.4), (0.45, 0.05), 0.0),
            cdmp.Box2D((0.1, -0.4), (0.45, 0.05), 0.0)]  # fmt: skip
    stages = []
    for flag in (True, False):
        # no time budget: on a busy machine a 1 s budget may cut refinement short
        fb = cdmp.load_planner("cascade-fallback", robot="disk2d", seed=3, time_limit=math.inf,
                               sampling={"repair_rounds": 0, "candidates": 1, "top_candidates": 1,
                                         "fallback_refine": flag})  # fmt: skip
        r = fb.plan([-0.7, 0.0], [0.7, 0.0], obstacles=trap)  # the same first draw
        stages.append(set(r.record.stages))
    assert "refine" in stages[0] and "refine" not in stages[1]
    with pytest.raises(ValueError, match="fallback_refine"):
        SamplingConfig().override({"fallback_refine": 1})
    from cdmp.cascade.model import read_configs
    from cdmp.planning import bundled_checkpoint

    assert read_configs(bundled_checkpoint("panda"))[1].fallback_refine is False


def test_the_fallback_repairs_first_only_where_its_sampling_says_so():
    """``fallback_repair``: with it (nav2d's default) cascade-fallback repairs a draw that
    fails the check before falling back; without it (the bundled Panda checkpoint) it falls
    back at once; ``cascade`` repairs either way. A bad value is refused."""
    import pytest

    import cdmp
    from cdmp.cascade.model import SamplingConfig, read_configs
    from cdmp.planning import bundled_checkpoint

    trap = [cdmp.Box2D((0.3, 0.0), (0.05, 0.8), 0.0), cdmp.Box2D((0.1, 0.4), (0.45, 0.05), 0.0),
            cdmp.Box2D((0.1, -0.4), (0.45, 0.05), 0.0)]  # fmt: skip
    stages = {}
    for name, flag in (("cascade-fallback", True), ("cascade-fallback", False),
                       ("cascade", False)):  # fmt: skip
        planner = cdmp.load_planner(name, robot="disk2d", seed=3, time_limit=math.inf,
                                    sampling={"candidates": 1, "top_candidates": 1,
                                              "attempts": 1, "replan_rounds": 0,
                                              "quick_top_candidates": 0,
                                              "fallback_refine": False,
                                              "fallback_repair": flag})  # fmt: skip
        r = planner.plan([-0.7, 0.0], [0.7, 0.0], obstacles=trap)  # the same first draw
        assert r.record.violations > 0, name
        stages[name, flag] = set(r.record.stages)
    assert "repair" in stages["cascade-fallback", True]
    assert "repair" not in stages["cascade-fallback", False]
    assert "fallback" in stages["cascade-fallback", False]
    assert "repair" in stages["cascade", False]
    with pytest.raises(ValueError, match="fallback_repair"):
        SamplingConfig().override({"fallback_repair": "no"})
    assert read_configs(bundled_checkpoint("panda"))[1].fallback_repair is False


def test_the_fallback_and_opt_planners_shortcut_the_plan_that_passes():
    """``cascade-fallback`` and ``cascade-opt`` shorten the plan that passes their check by
    shortcutting (stage ``shortcut``), and keep it valid; ``cascade`` (the paper's) does
    not."""
    import cdmp
    from cdmp.evaluation.metrics import score_trajectory
    from cdmp.robots import Disk2D
    from cdmp.types import Problem

    rocks = [cdmp.Circle((0.0, 0.25), 0.15), cdmp.Circle((0.1, -0.3), 0.15)]
    p = Problem("x", rocks, np.array([-0.7, 0.0]), np.array([0.7, 0.0]))
    lengths = {}
    for name in ("cascade", "cascade-fallback", "cascade-opt"):
        planner = cdmp.load_planner(name, robot="disk2d", seed=5, time_limit=math.inf)
        r = planner.plan(p.start, p.goal, obstacles=rocks)
        assert score_trajectory(Disk2D(0.03), p, r.trajectory).success, name
        assert ("shortcut" in r.record.stages) == (name != "cascade"), name
        lengths[name] = np.linalg.norm(np.diff(r.trajectory, axis=0), axis=1).sum()
    assert lengths["cascade-fallback"] <= lengths["cascade"] + 1e-9


def test_respace_spreads_states_evenly_on_the_same_polyline():
    from cdmp.cascade.refine import respace

    rng = np.random.default_rng(7)
    # a straight plan whose first motion is most of its length: evenly spaced after
    t = np.concatenate([[0.0], np.linspace(0.7, 1.0, 9)])
    a, b = rng.normal(size=(2, 7))
    line = torch.as_tensor(a + t[:, None] * (b - a))[None]
    out = respace(line, torch.ones(7))[0].numpy()
    np.testing.assert_array_equal(out[[0, -1]], line[0, [0, -1]].numpy())
    steps = np.linalg.norm(np.diff(out, axis=0), axis=1)
    np.testing.assert_allclose(steps, steps.mean(), rtol=1e-9)
    # a bent plan (three vertices): every new state lies on one of its two motions
    bent = torch.as_tensor(np.stack([a, 0.5 * (a + b) + 1.0, b]))
    bent = torch.cat([bent[:1], bent[1:2].expand(5, 7), bent[2:]])[None]  # repeated vertex
    out = respace(bent, torch.ones(7))[0].numpy()
    assert np.isfinite(out).all()
    v = bent[0, [0, 1, -1]].numpy()

    def off(p, u, w):  # distance from p to the segment u-w
        s = np.clip((p - u) @ (w - u) / ((w - u) @ (w - u)), 0, 1)
        return np.linalg.norm(p - (u + s * (w - u)))

    assert max(min(off(p, v[0], v[1]), off(p, v[1], v[2])) for p in out) < 1e-9


def test_refine_stops_where_done_says_and_returns_that_iterate():
    robot = make_robot("disk2d", {"radius": 0.05})
    p = Problem("g", [Circle((0.0, 0.03), 0.2)], np.array([-0.8, 0.0]), np.array([0.8, 0.0]))
    field = DistanceField.from_image(observe_image(p, robot.bounds, 64), robot.bounds)
    line = np.linspace(p.start, p.goal, 17)[None]
    asked = []

    def done(x):
        asked.append(x.copy())
        return len(asked) == 2

    cfg = RefineConfig(iterations=100, check_every=10)
    out = refine(line, field, robot, cfg, done=done)
    assert len(asked) == 2
    np.testing.assert_array_equal(out, asked[1])  # the iterate it was shown, ends exact
    np.testing.assert_array_equal(out[:, [0, -1]], line[:, [0, -1]])
    np.testing.assert_allclose(out, refine(line, field, robot, RefineConfig(iterations=20)),
                               atol=1e-6)  # fmt: skip


def test_cascade_opt_refines_a_passing_draw_only_for_refine_valid_steps():
    """Open space: the draw passes the check before refinement. ``refine_valid_steps`` 0:
    nothing refined (and no field made); > 0: refined for its path. A bad value is
    refused."""
    import pytest

    import cdmp
    from cdmp.cascade.model import SamplingConfig

    stages = {}
    for steps in (0, 5):
        sampling = {"refine_valid_steps": steps, "refine_respace": True}
        opt = cdmp.load_planner("cascade-opt", robot="disk2d", seed=3, time_limit=math.inf,
                                sampling=sampling)  # fmt: skip
        r = opt.plan([-0.7, 0.0], [0.7, 0.0], obstacles=[])
        assert r.record.violations == 0
        stages[steps] = set(r.record.stages)
    assert "refine" not in stages[0] and "refine" in stages[5]
    for bad in ({"refine_valid_steps": -1}, {"refine_lr": 0.0}, {"refine_respace": 1}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            SamplingConfig().override(bad)


def test_clearance_descent_points_out_of_the_obstacle_and_is_the_hinges_gradient():
    """For a disk by a circle: away from its centre, zero where the clearance asked is there;
    for the Panda: minus the finite-difference gradient of the collision hinge."""
    from cdmp.cascade.refine import _collision, clearance_descent

    disk = make_robot("disk2d")
    p = Problem("f", [Circle((0.0, 0.0), 0.3)], np.zeros(2), np.ones(2))
    f = DistanceField.from_image(observe_image(p, BOUNDS, 128), BOUNDS)
    q = np.array([[0.32, 0.0], [0.0, -0.31], [0.8, 0.8]])
    d = clearance_descent(q, f, disk)
    unit = d[:2] / np.linalg.norm(d[:2], axis=1, keepdims=True)
    np.testing.assert_allclose(unit, q[:2] / np.linalg.norm(q[:2], axis=1, keepdims=True),
                               atol=0.1)  # fmt: skip
    np.testing.assert_array_equal(d[2], 0.0)
    robot = make_robot("panda")
    rng = np.random.default_rng(4)
    box = Cuboid((0.45, 0.0, 0.45), (0.25, 0.25, 0.25))
    from cdmp.learned.observe import observe_points

    cloud = observe_points([box], np.zeros(7), rng, 2048, 0)[:, :3]
    field = DistanceField.from_points(cloud)
    cost, _ = _collision(field, robot, 0.03)
    many = rng.uniform(robot.lower, robot.upper, (300, 7))
    c = cost(torch.as_tensor(many[:, None], dtype=torch.float32))[0].detach().numpy()
    qs = many[c > 0][:4]  # states that come within the clearance asked of the box
    assert len(qs) == 4
    d = clearance_descent(qs, field, robot)
    assert (np.abs(d).max(1) > 0).all()
    eps = 1e-3
    for i in range(len(qs)):
        for j in range(7):
            e = np.zeros(7)
            e[j] = eps
            up = cost(torch.as_tensor((qs[i] + e)[None, None], dtype=torch.float32))[0]
            dn = cost(torch.as_tensor((qs[i] - e)[None, None], dtype=torch.float32))[0]
            fd = float(up - dn) / (2 * eps)
            assert abs(-fd - d[i, j]) < 0.05 * max(1.0, abs(fd)), (i, j, fd, d[i, j])


def test_repair_away_bends_by_the_observed_clearance_and_refines_nothing(monkeypatch):
    """``repair_away``: ``cascade`` (no refinement) makes the observation's field for repair,
    asks the descent of the invalid states, and still refines nothing; off, it asks none."""
    import cdmp
    import cdmp.cascade.planner as planner_mod
    from cdmp.cascade.model import SamplingConfig

    asked = []
    real = planner_mod.clearance_descent

    def counting(states, field, robot, *a):
        asked.append(len(states))
        return real(states, field, robot, *a)

    monkeypatch.setattr(planner_mod, "clearance_descent", counting)
    trap = [cdmp.Box2D((0.3, 0.0), (0.05, 0.8), 0.0), cdmp.Box2D((0.1, 0.4), (0.45, 0.05), 0.0),
            cdmp.Box2D((0.1, -0.4), (0.45, 0.05), 0.0)]  # fmt: skip
    for flag in (False, True):
        planner = cdmp.load_planner("cascade", robot="disk2d", seed=3, time_limit=math.inf,
                                    sampling={"candidates": 1, "top_candidates": 1,
                                              "attempts": 1, "replan_rounds": 0,
                                              "quick_top_candidates": 0,
                                              "repair_away": flag})  # fmt: skip
        asked.clear()  # not the warm-up's
        r = planner.plan([-0.7, 0.0], [0.7, 0.0], obstacles=trap)
        assert r.record.violations > 0 and "repair" in r.record.stages
        assert "refine" not in r.record.stages
        assert bool(asked) == flag
    with pytest.raises(ValueError, match="repair_away"):
        SamplingConfig().override({"repair_away": 1})
