"""A grid search for a disk robot against its image check: the 2D fallback's last resort.

A tree search (RRT-Connect) finds a passage a pixel wider than the disk by luck, in seconds
or not at all; a search over a grid of states finds it, or shows there is none at the
grid's resolution, in milliseconds. The grid covers the workspace at ``spacing``; a cell is
a state, an edge joins 8 neighbours. A cell's clearance is what the check's own estimate
leaves (:meth:`~cdmp.learned.observe.ImageChecker.clearance`, 1-Lipschitz), computed only
for the cells the search reaches; an edge between cells of clearances ``a`` and ``b`` is
taken only where ``a + b`` exceeds its length, so every point of it passes the check (no
motion of the path needs sampling to be trusted). A* with the straight-line distance to the
goal; the start and goal join the cells around them through the check's motion test.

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
def _cell_value(k, n1, org, h, grid, lo, hi, thresh, radius, cap) -> float:
    i, j = k // n1, k % n1
    return image_clearance_nb(org[0] + (i + 0.5) * h, org[1] + (j + 0.5) * h, grid, lo, hi,
                              radius, thresh, cap)  # fmt: skip


@nb.njit(cache=True)
def astar_nb(
    grid: np.ndarray, lo: np.ndarray, hi: np.ndarray, thresh: float, radius: float,
    org: np.ndarray, h: float, n0: int, n1: int,
    src: np.ndarray, src_cost: np.ndarray, dst: np.ndarray, goal: np.ndarray,
    max_expand: int,
) -> tuple[np.ndarray, int]:  # fmt: skip
    """A* over the ``n0 x n1`` cells (centres ``org + (i + 0.5, j + 0.5) * h``) of the image
    check (``grid``, ``lo``, ``hi``: :class:`ImageChecker`'s, its bounds the workspace the
    disk of ``radius`` stays in; ``thresh``: radius + margin) from the cells ``src (k,)``
    (flat indices, reached at ``src_cost``) to any cell of ``dst (m,)``, expanding at most
    ``max_expand`` cells -> ``(the cells of the path, first to last (``(0,)`` when none),
    the cells expanded)``. Values are computed when a cell is first reached."""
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
            hx = org[0] + (i + 0.5) * h - goal[0]
            hy = org[1] + (j + 0.5) * h - goal[1]
            heapq.heappush(heap, (cost[k] + HEURISTIC_WEIGHT * math.sqrt(hx * hx + hy * hy), k))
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
            val[k] = _cell_value(k, n1, org, h, grid, lo, hi, thresh, radius, cap)
        i, j = k // n1, k % n1
        for di in range(-1, 2):
            for dj in range(-1, 2):
                if di == 0 and dj == 0:
                    continue
                ii, jj = i + di, j + dj
                if ii < 0 or jj < 0 or ii >= n0 or jj >= n1:
                    continue
                m = ii * n1 + jj
                if done[m]:
                    continue
                if np.isnan(val[m]):
                    val[m] = _cell_value(m, n1, org, h, grid, lo, hi, thresh, radius, cap)
                step = diag if di != 0 and dj != 0 else h
                if val[m] <= 0.0 or val[k] + val[m] <= step:
                    continue  # a refused cell, or an edge the clearances do not cover
                c = cost[k] + step
                if c < cost[m]:
                    cost[m] = c
                    parent[m] = k
                    hx = org[0] + (ii + 0.5) * h - goal[0]
                    hy = org[1] + (jj + 0.5) * h - goal[1]
                    heapq.heappush(heap, (c + HEURISTIC_WEIGHT * math.sqrt(hx * hx + hy * hy), m))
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
    checker, start: np.ndarray, goal: np.ndarray, spacing: float, max_expand: int = 1 << 40
) -> np.ndarray | None:
    """A path ``(M, 2)`` from ``start`` to ``goal`` that ``checker`` (an
    :class:`~cdmp.learned.observe.ImageChecker`) passes, found on a grid of cells
    ``spacing`` apart (see the module's docstring); its vertices only where it turns. None
    when the ends are refused, no path exists at this resolution, or none was found within
    ``max_expand`` expanded cells."""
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
    cells, _ = astar_nb(checker.grid, lo, hi, checker.radius + checker.margin,
                        checker.radius, org, h, n0, n1, src, src_cost, dst, goal,
                        max_expand)  # fmt: skip
    if not len(cells):
        return None
    centres = org + (np.c_[cells // n1, cells % n1] + 0.5) * h
    return _straight(np.vstack([start, centres, goal]))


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


# cells expanded per second on a 256-pixel image (2 cores, measured 1.3-2.1 M/s; taken low:
# the arrays of a finer look's grid take time to make too); a finer image visits more
# pixels per cell: the rate scales with its pixel
EXPAND_RATE_256 = 1.5e6


def grid_fallback(
    checker, start: np.ndarray, goal: np.ndarray, t_end: float, max_looks: int = 3
) -> tuple[np.ndarray | None, object, int]:
    """:func:`grid_plan` on ``checker`` and then on its finer looks (at most ``max_looks`` in
    all, each on cells half its pixel apart) until one finds a path or ``time.perf_counter()``
    passes ``t_end`` (each search stops after the cells the time left allows at
    :data:`EXPAND_RATE_256`) -> ``(path (M, 2) or None, the checker it passes, the look's
    image size, 0 if none)``."""
    for look in looks(checker, max_looks, t_end):
        left = t_end - time.perf_counter()
        if left <= 0:
            break
        size = look.grid.shape[0]
        cells = int(left * EXPAND_RATE_256 * 256 / size) + 1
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
