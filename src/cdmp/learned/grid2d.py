"""A grid search for a disk robot against its image check: the 2D fallback's last resort.

A tree search (RRT-Connect) finds a passage a pixel wider than the disk by luck, in seconds
or not at all; a search over a grid of states finds it, or shows there is none at the
grid's resolution, in milliseconds. The grid covers the workspace at ``spacing``; a cell is
a state, an edge joins 8 neighbours. A cell's clearance is what the check's own estimate
leaves (:meth:`~cdmp.learned.observe.ImageChecker.clearance`, 1-Lipschitz), computed only
for the cells the search reaches; an edge between cells of clearances ``a`` and ``b`` is
taken only where ``a + b`` exceeds its length, so every point of it passes the check (no
motion of the path needs sampling to be trusted). A* with the straight-line distance to the
goal, or, sharper, the distance to go over a coarse grid that relaxes the check (below);
the start and goal join the cells around them through the check's motion test.

The coarse distance to go (:func:`coarse_to_go_nb`): cells of side ``H`` (128 or so a side,
and no wider than half the check's threshold), each open where the check's clearance at its
centre exceeds ``-H``, joined by 8 neighbours, and Dijkstra's distances from the goal's cell
over them. Every cell the fine search may pass lies within ``H / sqrt 2`` of the centre of
its coarse cell, so (the clearance being 1-Lipschitz) that coarse cell is open, and a fine
path's coarse cells are a coarse path: the relaxation closes nothing the fine search could
pass. Where the check leaves one narrow passage the fine search then follows it, instead of
filling every cell nearer the goal first (on a 1,024-pixel look: millions of cells).

Where a problem is drawn, not only seen, the check can look again at a finer image
(``checker.finer``: the same margin in pixels, so a smaller one in the workspace's units),
which opens passages that the coarser image's margin closes: :func:`grid_fallback` climbs
those looks while time is left.
"""

from __future__ import annotations

import heapq
import math
import time

import numba as nb
import numpy as np

from cdmp.learned.observe import image_clearance_nb

# how far (in cells) around the start and the goal the search looks for cells to join
JOIN_CELLS = 2
# A*'s weight on the distance to go: > 1 expands fewer cells for a longer path (shortcut
# afterwards), and still finds a path wherever one exists on the grid
HEURISTIC_WEIGHT = 2.0


@nb.njit(cache=True)
def _cell_value(k, n1, org, h, grid, lo, hi, thresh, radius, cap, far, block) -> float:
    """:func:`image_clearance_nb` (capped at ``cap``) at cell ``k``'s centre; where ``far``
    (:func:`far_bound`: a lower bound of the image's estimate less the threshold over each
    block of ``block`` pixels) already clears ``cap`` there, the same value without visiting
    a pixel."""
    i, j = k // n1, k % n1
    x, y = org[0] + (i + 0.5) * h, org[1] + (j + 0.5) * h
    if far.shape[0] > 0:
        walls = min(x - lo[0], hi[0] - x, y - lo[1], hi[1] - y) - radius
        if walls <= 0.0:
            return walls
        s = grid.shape[0]
        c = min(far.shape[1] - 1, max(0, int((x - lo[0]) * s / ((hi[0] - lo[0]) * block))))
        r = min(far.shape[0] - 1, max(0, int((hi[1] - y) * s / ((hi[1] - lo[1]) * block))))
        if far[r, c] >= cap:
            return min(walls, cap)
    return image_clearance_nb(x, y, grid, lo, hi, radius, thresh, cap)


# the blocks of far_bound: at most this many a side (a 1,024-pixel look in blocks of 4)
FAR_BLOCKS = 256


def far_bound(checker) -> tuple[np.ndarray, int]:
    """For the image check ``checker``: ``(far (B, B), block)``, the image in blocks of
    ``block x block`` pixels (``B = S / block`` at most :data:`FAR_BLOCKS`), and for each block
    a lower bound, anywhere in it, of the check's estimate less its threshold (before the
    cap): the distance from the block's centre to the nearest occupied block's centre (an
    exact distance transform, in numba), less what a point and an occupied pixel centre can
    lie from their blocks' centres, plus the smallest offset, less ``radius + margin``."""
    from cdmp.learned.cloud_kernels import _FAR, _edt_nb

    grid = checker.grid
    s = grid.shape[0]
    block = max(1, s // FAR_BLOCKS)
    b = s // block
    occ = np.isfinite(grid[: b * block, : b * block]).reshape(b, block, b, block).any(axis=(1, 3))
    if not occ.any() or b * block != s:
        return np.zeros((0, 0)), block
    d2 = np.where(occ.ravel(), 0.0, _FAR)
    _edt_nb(d2, 1, b, b)
    lo, hi = checker.bounds
    pixel = (np.asarray(hi, np.float64) - np.asarray(lo, np.float64)) / s
    # distances in blocks scaled by the shorter side of a pixel, the slack by the diagonal
    slack = 0.5 * (2 * block - 1) * float(np.hypot(*pixel))
    off = float(grid[np.isfinite(grid)].min())
    dist = np.sqrt(d2).reshape(b, b) * block * float(pixel.min())
    return dist - slack + off - (checker.radius + checker.margin), block


# a cell's 8 neighbours, in the order both searches visit them (ties in the heap break the
# same way run to run)
EIGHT = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


@nb.njit(cache=True, inline="always")
def _neighbour(i: int, j: int, di: int, dj: int, n0: int, n1: int) -> int:
    """The flat index of cell ``(i + di, j + dj)`` of an ``n0 x n1`` grid, -1 off it."""
    ii, jj = i + di, j + dj
    if ii < 0 or jj < 0 or ii >= n0 or jj >= n1:
        return -1
    return ii * n1 + jj


# the coarse grid's cells per side (at most; finer where half the check's threshold is
# smaller than the workspace over this)
COARSE_CELLS = 128


@nb.njit(cache=True)
def _to_go(x, y, goal, org, togo, side, big) -> float:
    """The search's estimate of the distance to go from ``(x, y)``: the straight line's,
    or, with a coarse field ``togo`` (cells of ``side`` from ``org``), the larger of that
    and the field's at the point's cell less one and a half cells (the point's distance
    from its cell's centre, and the centre's from the goal's), or the line's plus ``big``
    where the field has no way to the goal."""
    dx, dy = x - goal[0], y - goal[1]
    line = math.sqrt(dx * dx + dy * dy)
    if togo.shape[0] == 0:
        return line
    a = min(togo.shape[0] - 1, max(0, int((x - org[0]) / side)))
    b = min(togo.shape[1] - 1, max(0, int((y - org[1]) / side)))
    d = togo[a, b]
    if d == np.inf:
        return line + big
    return max(line, d - 1.5 * side)


@nb.njit(cache=True)
def coarse_to_go_nb(
    grid: np.ndarray, lo: np.ndarray, hi: np.ndarray, thresh: float, radius: float,
    org: np.ndarray, side: float, m0: int, m1: int, goal: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """Dijkstra's distance (8 neighbours, between centres) from the goal's cell to every
    cell of the ``m0 x m1`` coarse grid (cells of ``side`` from ``org``) over the open
    ones: those where the image check (``grid``, ``lo``, ``hi``, ``thresh``, ``radius``, as
    :func:`astar_nb` takes them) leaves a clearance above ``-side`` -> ``(m0, m1)``, inf
    where closed or out of reach. The goal's own cell counts as open."""
    n = m0 * m1
    opened = np.zeros(n, np.int8)  # 0 not looked at, 1 open, 2 closed
    dist = np.full(n, np.inf)
    done = np.zeros(n, np.bool_)
    a = min(m0 - 1, max(0, int((goal[0] - org[0]) / side)))
    b = min(m1 - 1, max(0, int((goal[1] - org[1]) / side)))
    g = a * m1 + b
    opened[g] = 1
    dist[g] = 0.0
    heap = [(0.0, np.int64(g))]
    diag = math.sqrt(2.0) * side
    while len(heap) > 0:
        d, k = heapq.heappop(heap)
        if done[k]:
            continue
        done[k] = True
        i, j = k // m1, k % m1
        for di, dj in EIGHT:
            m = _neighbour(i, j, di, dj, m0, m1)
            if m < 0 or done[m]:
                continue
            if opened[m] == 0:
                x, y = org[0] + (i + di + 0.5) * side, org[1] + (j + dj + 0.5) * side
                # clearance > -side, asked as a clearance > 0 of the threshold less side
                ok = image_clearance_nb(x, y, grid, lo, hi, radius - side, thresh - side,
                                        side) > 0.0  # fmt: skip
                opened[m] = 1 if ok else 2
            if opened[m] != 1:
                continue
            c = d + (diag if di != 0 and dj != 0 else side)
            if c < dist[m]:
                dist[m] = c
                heapq.heappush(heap, (c, m))
    return dist.reshape(m0, m1)


@nb.njit(cache=True)
def astar_nb(
    grid: np.ndarray, lo: np.ndarray, hi: np.ndarray, thresh: float, radius: float,
    org: np.ndarray, h: float, n0: int, n1: int,
    src: np.ndarray, src_cost: np.ndarray, dst: np.ndarray, goal: np.ndarray,
    max_expand: int, togo: np.ndarray, side: float, big: float, far: np.ndarray, block: int,
) -> tuple[np.ndarray, int]:  # fmt: skip
    """A* over the ``n0 x n1`` cells (centres ``org + (i + 0.5, j + 0.5) * h``) of the image
    check (``grid``, ``lo``, ``hi``: :class:`ImageChecker`'s, its bounds the workspace the
    disk of ``radius`` stays in; ``thresh``: radius + margin) from the cells ``src (k,)``
    (flat indices, reached at ``src_cost``) to any cell of ``dst (m,)``, expanding at most
    ``max_expand`` cells -> ``(the cells of the path, first to last (``(0,)`` when none),
    the cells expanded)``. Values are computed when a cell is first reached. The estimate of
    the distance to go is the straight line's, or, with ``togo`` ``(m0, m1)`` (shape
    ``(0, 0)``: none; cells of ``side``), the estimate of :func:`_to_go`. ``far``, ``block``:
    :func:`far_bound`'s (shape ``(0, 0)``: none), which settles the cells far from every
    obstacle without visiting a pixel (the same values)."""
    ncell = n0 * n1
    cap = 2.0 * h
    val = np.full(ncell, np.nan)
    cost = np.full(ncell, np.inf)
    parent = np.full(ncell, -1, dtype=np.int64)
    done = np.zeros(ncell, dtype=np.bool_)
    is_dst = np.zeros(ncell, dtype=np.bool_)
    for k in dst:
        is_dst[k] = True
    heap = [(0.0, np.int64(0))]
    heap.pop()
    for t in range(src.shape[0]):
        k = src[t]
        if src_cost[t] < cost[k]:
            cost[k] = src_cost[t]
            i, j = k // n1, k % n1
            est = _to_go(org[0] + (i + 0.5) * h, org[1] + (j + 0.5) * h, goal, org, togo,
                         side, big)  # fmt: skip
            heapq.heappush(heap, (cost[k] + HEURISTIC_WEIGHT * est, k))
    diag = math.sqrt(2.0) * h
    end = -1
    expanded = 0
    while len(heap) > 0 and expanded < max_expand:
        _, k = heapq.heappop(heap)
        if done[k]:
            continue
        done[k] = True
        expanded += 1
        if is_dst[k]:
            end = k
            break
        if np.isnan(val[k]):
            val[k] = _cell_value(k, n1, org, h, grid, lo, hi, thresh, radius, cap, far, block)
        i, j = k // n1, k % n1
        for di, dj in EIGHT:
            m = _neighbour(i, j, di, dj, n0, n1)
            if m < 0 or done[m]:
                continue
            if np.isnan(val[m]):
                val[m] = _cell_value(m, n1, org, h, grid, lo, hi, thresh, radius, cap, far,
                                     block)  # fmt: skip
            step = diag if di != 0 and dj != 0 else h
            if val[m] <= 0.0 or val[k] + val[m] <= step:
                continue  # a refused cell, or an edge the clearances do not cover
            c = cost[k] + step
            if c < cost[m]:
                cost[m] = c
                parent[m] = k
                est = _to_go(org[0] + (i + di + 0.5) * h, org[1] + (j + dj + 0.5) * h, goal,
                             org, togo, side, big)  # fmt: skip
                heapq.heappush(heap, (c + HEURISTIC_WEIGHT * est, m))
    if end < 0:
        return np.zeros(0, dtype=np.int64), expanded
    n = 1
    k = end
    while parent[k] >= 0:
        k = parent[k]
        n += 1
    out = np.empty(n, dtype=np.int64)
    k = end
    for t in range(n - 1, -1, -1):
        out[t] = k
        k = parent[k]
    return out, expanded


def _straight(path: np.ndarray) -> np.ndarray:
    """``path (M, 2)`` without the vertices inside straight runs (the same polyline)."""
    if len(path) < 3:
        return path
    d = np.diff(path, axis=0)
    cross = d[:-1, 0] * d[1:, 1] - d[:-1, 1] * d[1:, 0]
    dot = (d[:-1] * d[1:]).sum(axis=1)
    keep = np.r_[True, (np.abs(cross) > 1e-12) | (dot <= 0), True]
    return path[keep]


def grid_plan(
    checker, start: np.ndarray, goal: np.ndarray, spacing: float, max_expand: int = 1 << 40,
    coarse: bool = True, far: bool = True,
) -> np.ndarray | None:  # fmt: skip
    """A path ``(M, 2)`` from ``start`` to ``goal`` that ``checker`` (an
    :class:`~cdmp.learned.observe.ImageChecker`) passes, found on a grid of cells
    ``spacing`` apart (see the module's docstring); its vertices only where it turns. None
    when the ends are refused, no path exists at this resolution, or none was found within
    ``max_expand`` expanded cells. ``coarse``: the search steered by the coarse distance to
    go (the module's docstring), else by the straight line alone (the reference); where
    that distance says the goal is out of reach, there is no path (None at once). ``far``:
    the cells far from every obstacle settled by :func:`far_bound` (the same search, faster),
    else each by its pixels (the reference)."""
    start, goal = np.asarray(start, np.float64), np.asarray(goal, np.float64)
    if not checker.states_valid(np.stack([start, goal])).all():
        return None
    if checker.motions_valid(start[None], goal[None])[0]:
        return np.stack([start, goal])
    lo, hi = np.asarray(checker.bounds[0], np.float64), np.asarray(checker.bounds[1], np.float64)
    h = float(spacing)
    n0, n1 = (int(math.ceil((hi[d] - lo[d]) / h)) for d in (0, 1))
    org = lo.copy()

    def near(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # the cells around p that p reaches by a motion the check passes (and their distance)
        i0, j0 = ((p - org) / h - 0.5).round().astype(int)
        ij = np.array([(i, j) for i in range(i0 - JOIN_CELLS, i0 + JOIN_CELLS + 1)
                       for j in range(j0 - JOIN_CELLS, j0 + JOIN_CELLS + 1)
                       if 0 <= i < n0 and 0 <= j < n1])  # fmt: skip
        if not len(ij):
            return np.zeros(0, np.int64), np.zeros(0)
        c = org + (ij + 0.5) * h
        ok = checker.states_valid(c) & checker.motions_valid(np.repeat(p[None], len(c), 0), c)
        return (ij[ok, 0] * n1 + ij[ok, 1]).astype(np.int64), np.linalg.norm(c[ok] - p, axis=1)

    src, src_cost = near(start)
    dst, _ = near(goal)
    if not len(src) or not len(dst):
        return None
    thresh = checker.radius + checker.margin
    togo, side = np.zeros((0, 0)), 0.0
    if coarse:
        side = min(float(np.max(hi - lo)) / COARSE_CELLS, 0.5 * thresh)
        m0, m1 = (int(math.ceil((hi[d] - lo[d]) / side)) for d in (0, 1))
        togo = coarse_to_go_nb(checker.grid, lo, hi, thresh, checker.radius, org, side, m0,
                               m1, goal)  # fmt: skip
        ij = np.minimum(((start - org) / side).astype(np.int64), [m0 - 1, m1 - 1])
        ahead = float(togo[max(0, ij[0]), max(0, ij[1])])
        if not np.isfinite(ahead):
            return None  # the relaxation has no way: neither has the check
    big = 10.0 * float(np.sum(hi - lo))  # more than any path over the grid's cells
    bound, block = far_bound(checker) if far else (np.zeros((0, 0)), 1)
    cells, _ = astar_nb(checker.grid, lo, hi, thresh, checker.radius, org, h, n0, n1, src,
                        src_cost, dst, goal, max_expand, togo, side, big, bound,
                        block)  # fmt: skip
    if not len(cells):
        return None
    centres = org + (np.c_[cells // n1, cells % n1] + 0.5) * h
    return _straight(np.vstack([start, centres, goal]))


def pull_string(path: np.ndarray, checker, window: int = 16) -> np.ndarray:
    """``path (M, 2)`` (valid under ``checker``) with its corners cut: from each vertex kept,
    straight to the farthest of the next ``window`` vertices that ``checker``'s motion test
    passes (one batched call per vertex kept), the ends kept -> ``(M', 2)``, ``M' <= M``,
    every motion of it passed by that test. A grid path's hundreds of short steps become a
    few straight motions, for OMPL's shortcut (a call into Python per motion) to take in
    milliseconds."""
    path = np.asarray(path, dtype=np.float64)
    out, i = [0], 0
    while i < len(path) - 1:
        ahead = np.arange(i + 1, min(len(path), i + 1 + window))
        ok = checker.motions_valid(np.repeat(path[i][None], len(ahead), 0), path[ahead])
        ok[0] = True  # the path's own motion (passed before)
        i = int(ahead[np.nonzero(ok)[0][-1]])
        out.append(i)
    return path[out]


def looks(checker, most: int, t_end: float = math.inf):
    """``checker``, then its finer looks (``checker.finer()``, while it has one): at most
    ``most`` in all, and none drawn once ``time.perf_counter()`` has passed ``t_end`` (a
    look is an image drawn: 2048 pixels a side take ~0.4 s)."""
    for n in range(most):
        yield checker
        finer = getattr(checker, "finer", None)
        if finer is None or n + 1 == most or time.perf_counter() >= t_end:
            return
        checker = finer()


# cells expanded per second, on any look (2 cores, measured 1.4 M/s on a 256-pixel image and
# 1.9 M/s on 512 and 1,024 pixels, where far_bound settles most cells without visiting a
# pixel; before it, a finer image's cell visited more pixels: 1.3-2.1 M/s at 256, 0.6 M/s at
# 1,024; taken low)
EXPAND_RATE = 1.2e6
# the share of the time left that the last look's search leaves to what follows it (the
# path's corners cut, shortcut, spread and checked, and the search's own set-up: about 0.1 s
# of 0.45 on a 1,024 look)
FINISH_SHARE = 0.25


def grid_fallback(
    checker, start: np.ndarray, goal: np.ndarray, t_end: float, max_looks: int = 3
) -> tuple[np.ndarray | None, object, int]:
    """:func:`grid_plan` on ``checker`` and then on its finer looks (at most ``max_looks`` in
    all, each on cells half its pixel apart) until one finds a path or ``time.perf_counter()``
    passes ``t_end`` (each search stops after the cells the time left allows at
    :data:`EXPAND_RATE`) -> ``(path (M, 2) or None, the checker it passes, the look's
    image size, 0 if none)``."""
    for n, look in enumerate(looks(checker, max_looks, t_end)):
        left = t_end - time.perf_counter()
        if left <= 0:
            break
        size = look.grid.shape[0]
        last = n + 1 == max_looks or getattr(look, "finer", None) is None
        # the last look leaves a share of the time for what the caller does with its path
        cells = int(left * (1 - FINISH_SHARE * last) * EXPAND_RATE) + 1
        path = grid_plan(look, start, goal, 0.5 * look.pixel, cells)
        if path is not None:
            return path, look, size
    return None, checker, 0


def warm_up() -> None:
    """Compile (or load) the search's kernels on a made-up check: a wall with a gap."""
    from cdmp.learned.observe import ImageChecker

    img = np.zeros((32, 32), dtype=np.float32)
    img[:, 15:17] = 1.0
    img[14:18, 15:17] = 0.0
    checker = ImageChecker.from_image(img, np.array([[-1.0, -1.0], [1.0, 1.0]]), 0.05, 0.01)
    grid_plan(checker, np.array([-0.5, -0.8]), np.array([0.5, -0.8]), 0.5 * checker.pixel)
