"""The disk's grid search against its image check (:mod:`cdmp.learned.grid2d`)."""

from __future__ import annotations

import numpy as np

from cdmp.learned.grid2d import grid_fallback, grid_plan
from cdmp.learned.observe import ImageChecker, drawn_image_check, observe_image
from cdmp.robots import Disk2D
from cdmp.robots.base import path_valid
from cdmp.types import Box2D, Circle, Problem


def _wall_with_gap(gap: float) -> list:
    """A wall across x = 0 with one opening of width ``gap`` centred at y = 0.1."""
    top, bottom = 0.1 + gap / 2, 0.1 - gap / 2  # the wall's ends at the gap
    return [Box2D((0.0, (top + 1.0) / 2), (0.04, 1.0 - top)),
            Box2D((0.0, (bottom - 1.0) / 2), (0.04, bottom + 1.0))]  # fmt: skip


def _dense_states(path: np.ndarray, step: float) -> np.ndarray:
    """Every point ``step`` apart (or closer) along ``path (M, 2)``'s motions."""
    out = [path[:1]]
    for a, b in zip(path[:-1], path[1:]):
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / step)) + 1)
        out.append(a + np.linspace(0, 1, n)[1:, None] * (b - a))
    return np.vstack(out)


def test_the_check_clearance_is_the_brute_force_minimum_over_occupied_centres():
    """``ImageChecker.clearance`` (the numba kernel visits only the pixels nearby) against
    the minimum over every occupied pixel centre, and the walls, computed in numpy."""
    robot = Disk2D(0.03)
    p = Problem("x", [Circle((0.2, -0.1), 0.17), Box2D((-0.4, 0.3), (0.2, 0.06))],
                np.zeros(2), np.zeros(2))  # fmt: skip
    check = ImageChecker.from_image(observe_image(p, robot.bounds, 64), robot.bounds, 0.03, 0.01)
    q = np.random.default_rng(0).uniform(-1, 1, size=(3000, 2))
    cap = 0.05
    got = check.clearance(q, cap)
    rows, cols = np.nonzero(np.isfinite(check.grid))
    px = 2.0 / 64
    centres = np.c_[-1 + (cols + 0.5) * px, 1 - (rows + 0.5) * px]
    est = (np.linalg.norm(q[:, None] - centres[None], axis=2) + check.grid[rows, cols]).min(1)
    walls = np.minimum(q + 1, 1 - q).min(1) - 0.03
    ref = np.minimum(np.minimum(est - 0.04, walls), cap)
    free = ref > 0
    assert free.sum() > 1000 and (~free).sum() > 300
    np.testing.assert_allclose(got[free], ref[free], atol=1e-12)
    assert (got[~free] <= 0).all()  # a refused state's value is cut short, never positive
    assert ((got > 0) == check.states_valid(q)).all()


def test_the_grid_search_threads_a_gap_a_little_wider_than_the_check_asks():
    """A gap of 0.08 for a disk of diameter 0.06 with a margin of 0.005: every point along
    the path's motions (sampled far finer than the check samples) passes the check, and the
    path is free against the true wall."""
    robot = Disk2D(0.03)
    p = Problem("gap", _wall_with_gap(0.08), np.array([-0.6, -0.5]), np.array([0.6, -0.6]))
    check = drawn_image_check(p, robot, 256, 0.005, 0.002)
    assert not check.motions_valid(p.start[None], p.goal[None])[0]
    path = grid_plan(check, p.start, p.goal, 0.5 * check.pixel)
    assert path is not None
    np.testing.assert_array_equal(path[0], p.start)
    np.testing.assert_array_equal(path[-1], p.goal)
    assert check.states_valid(_dense_states(path, 1e-4)).all()
    assert path_valid(robot.bind(p.obstacles), path)
    # ... and where the wall has no gap, there is no path
    closed = Problem("closed", _wall_with_gap(0.0), p.start, p.goal)
    assert grid_plan(drawn_image_check(closed, robot, 256, 0.005, 0.002), p.start, p.goal,
                     0.5 * check.pixel) is None  # fmt: skip


def test_a_finer_look_opens_a_gap_that_the_images_margin_closes():
    """A gap 5 mm wider than the disk: on the 256-pixel image the margin (5.1 mm) closes it;
    the finer looks (the margin halved with the pixel) open it, and the path they find is
    free against the true wall."""
    import time

    robot = Disk2D(0.03)
    p = Problem("tight", _wall_with_gap(0.065), np.array([-0.6, -0.5]), np.array([0.6, -0.6]))
    check = drawn_image_check(p, robot, 256, 0.0051, 0.25 * 2 / 64)
    assert grid_plan(check, p.start, p.goal, 0.5 * check.pixel) is None
    path, look, size = grid_fallback(check, p.start, p.goal, time.perf_counter() + 30.0)
    assert path is not None and size in (512, 1024)
    assert look.margin < check.margin and look.pixel < check.pixel
    assert path_valid(look, path)
    assert path_valid(robot.bind(p.obstacles), path)


def test_the_seeded_fallback_solves_a_tight_gap_with_the_grid_search():
    """Before the grid search, the fallback's RRT-Connect on the 256-pixel check had no way
    through (its margin closes the gap) and failed; now the plan is found on a finer look,
    and it is free against the truth."""
    from cdmp.cascade.planner import seeded_fallback
    from cdmp.evaluation.metrics import score_trajectory

    robot = Disk2D(0.03)
    p = Problem("tight", _wall_with_gap(0.065), np.array([-0.6, -0.5]), np.array([0.6, -0.6]))
    check = drawn_image_check(p, robot, 256, 0.0051, 0.25 * 2 / 64)
    straight = np.linspace(p.start, p.goal, 64)
    detail: dict = {}
    out, how = seeded_fallback(straight, check, robot, 30.0, detail)
    assert how == "whole" and detail["fallback_look"] in (512, 1024)
    assert len(out) >= 64
    assert score_trajectory(robot, p, out).success


def test_the_looks_draw_no_image_beyond_the_last_one_asked_for():
    """Each finer look is an image drawn (2048 pixels a side: ~0.4 s): ``looks`` draws the
    ones it yields and no more (the first form drew the next before its caller stopped, and
    a failing 2D fallback overran a 1 s budget by 0.3 s), and none once time is up."""
    from cdmp.learned.grid2d import looks

    robot = Disk2D(0.03)
    p = Problem("x", [Circle((0.0, 0.0), 0.2)], np.array([-0.8, 0.0]), np.array([0.8, 0.0]))
    drawn = []

    def counted(check):
        finer = check.finer

        def draw():
            drawn.append(1)
            return counted(finer())

        check.finer = draw
        return check

    base = counted(drawn_image_check(p, robot, 64, 0.02, 0.01))
    assert [c.grid.shape[0] for c in looks(base, 3)] == [64, 128, 256] and len(drawn) == 2
    drawn.clear()
    assert [c.grid.shape[0] for c in looks(base, 1)] == [64] and not drawn
    assert [c.grid.shape[0] for c in looks(base, 3, t_end=0.0)] == [64] and not drawn
