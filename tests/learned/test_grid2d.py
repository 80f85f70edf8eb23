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


def _maze(seed: int) -> Problem:
    """Walls across the square at random heights, each with one gap a few millimetres wider
    to two centimetres wider than the disk's diameter (0.06), start below and goal above."""
    g = np.random.default_rng(seed)
    obstacles = []
    for y in (-0.5, 0.0, 0.5):
        x, gap = g.uniform(-0.7, 0.7), 0.06 + g.uniform(0.0, 0.02)
        left, right = x - gap / 2, x + gap / 2
        obstacles += [Box2D(((left - 1) / 2, y), (left + 1, 0.04)),
                      Box2D(((right + 1) / 2, y), (1 - right, 0.04))]  # fmt: skip
    obstacles.append(Circle((g.uniform(-0.5, 0.5), 0.25), 0.1))
    return Problem(f"maze{seed}", obstacles, np.array([-0.2, -0.85]), np.array([0.3, 0.85]))


def test_the_search_steered_by_the_coarse_field_finds_a_path_where_the_plain_one_does():
    """On walls with gaps up to 2 cm wider than the disk, at three looks: the search steered
    by the coarse distance to go finds a path where the plain one (the straight line's
    estimate, the reference) does and only there, each free against its look and the true
    walls, and it expands fewer cells to find it."""
    from cdmp.learned import grid2d

    robot = Disk2D(0.03)
    found = {True: 0, False: 0}
    calls: list = []
    plain_astar = grid2d.astar_nb

    def counted(*args):
        out = plain_astar(*args)
        calls.append(out[1])
        return out

    grid2d.astar_nb = counted
    try:
        for seed in range(4):
            p = _maze(seed)
            for look in grid2d.looks(drawn_image_check(p, robot, 128, 0.0051, 0.25 * 2 / 64), 3):
                h = 0.5 * look.pixel
                calls.clear()
                path = grid_plan(look, p.start, p.goal, h, coarse=False)
                steered = grid_plan(look, p.start, p.goal, h)
                assert (path is None) == (steered is None)
                if path is not None:
                    assert path_valid(look, steered)
                    assert path_valid(robot.bind(p.obstacles), steered)
                    assert calls[1] < calls[0]
                found[path is not None] += 1
    finally:
        grid2d.astar_nb = plain_astar
    assert found[True] and found[False]  # some looks open their gaps, some do not


def test_the_search_reached_from_the_start_lies_where_the_coarse_field_is_finite():
    """Every cell the fine search could reach from the start (a flood over the free cells
    and their 8 neighbours: more than it reaches) lies in a coarse cell of finite distance
    to go: the relaxation closes nothing (the module's argument)."""
    import math

    from scipy import ndimage

    from cdmp.learned.grid2d import COARSE_CELLS, coarse_to_go_nb

    robot = Disk2D(0.03)
    p = Problem("gap", _wall_with_gap(0.07), np.array([-0.6, -0.5]), np.array([0.6, -0.6]))
    look = drawn_image_check(p, robot, 512, 0.0051 / 2, 0.25 * 2 / 128)
    lo, hi = (np.asarray(b, np.float64) for b in look.bounds)
    h = 0.5 * look.pixel
    n = int(round(2 / h))
    ij = np.argwhere(np.ones((n, n)))
    val = look.clearance(lo + (ij + 0.5) * h, 1e-6).reshape(n, n)
    # a flood of the free cells over 8 neighbours holds every cell the search reaches (its
    # edges join 8 neighbours, both free, and ask more: their clearances cover the step)
    lab, _ = ndimage.label(val > 0, structure=np.ones((3, 3)))
    s = tuple(((p.start - lo) / h).astype(int))
    gcell = tuple(((p.goal - lo) / h).astype(int))
    assert lab[s] and lab[s] == lab[gcell]
    reach = ij[(lab == lab[s]).ravel()]
    thresh = look.radius + look.margin
    side = min(2.0 / COARSE_CELLS, 0.5 * thresh)
    m = int(math.ceil(2.0 / side))
    togo = coarse_to_go_nb(look.grid, lo, hi, thresh, look.radius, lo.copy(), side, m, m, p.goal)
    cells = np.minimum(((lo + (reach + 0.5) * h) - lo) // side, m - 1).astype(int)
    assert np.isfinite(togo[cells[:, 0], cells[:, 1]]).all()


def test_pulling_the_string_keeps_the_path_valid_and_its_ends():
    """A grid path's corners cut: the same ends, fewer vertices, no longer, and every motion
    passes the check it was cut against."""
    from cdmp.cascade.planner import path_length
    from cdmp.learned.grid2d import pull_string

    robot = Disk2D(0.03)
    p = Problem("gap", _wall_with_gap(0.08), np.array([-0.6, -0.5]), np.array([0.6, -0.6]))
    check = drawn_image_check(p, robot, 256, 0.005, 0.002)
    path = grid_plan(check, p.start, p.goal, 0.5 * check.pixel)
    pulled = pull_string(path, check)
    np.testing.assert_array_equal(pulled[[0, -1]], path[[0, -1]])
    assert len(pulled) < len(path) and path_length(pulled) <= path_length(path) + 1e-12
    assert check.motions_valid(pulled[:-1], pulled[1:]).all()
    assert path_valid(robot.bind(p.obstacles), pulled)


def test_the_far_bound_is_a_lower_bound_and_leaves_the_search_as_it_was():
    """far_bound's value at a point's block never exceeds the check's estimate there less
    its threshold (computed pixel by pixel, uncapped), on images of 256 and 1,024 pixels
    (blocks of 1 and 4); and the search that settles far cells by it finds the same path,
    cell for cell, as the one that visits each cell's pixels."""
    from cdmp.learned.grid2d import far_bound
    from cdmp.learned.observe import image_value_nb

    robot = Disk2D(0.03)
    g = np.random.default_rng(2)
    found = 0
    for size in (256, 1024):
        p = _maze(7)
        look = drawn_image_check(p, robot, size, 0.0051 * 256 / size, 0.002)
        far, block = far_bound(look)
        assert block == size // 256 and far.shape == (256, 256)
        lo, hi = (np.asarray(b, np.float64) for b in look.bounds)
        q = g.uniform(-1, 1, (4000, 2))
        exact = np.array([image_value_nb(x, y, look.grid, lo, hi, look.radius + look.margin,
                                         1e9) for x, y in q])  # fmt: skip
        c = np.minimum(((q[:, 0] - lo[0]) / (2 / 256)).astype(int), 255)
        r = np.minimum(((hi[1] - q[:, 1]) / (2 / 256)).astype(int), 255)
        assert (far[r, c] <= exact + 1e-12).all()
        assert (far[r, c] > 0.05).mean() > 0.3  # and it settles much of the open space
        h = 0.5 * look.pixel
        a = grid_plan(look, p.start, p.goal, h, far=False)
        b = grid_plan(look, p.start, p.goal, h)
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_array_equal(a, b)
            found += 1
    assert found
