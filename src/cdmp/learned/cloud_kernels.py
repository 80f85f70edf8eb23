"""The point-cloud check's kernels: the observed points in a uniform hashed grid (one per
problem), and the Panda's spheres tested against it along each motion, in numba.

Each sphere ``s`` asks for its own ``margin[s]`` of clearance (what the points' cover needs
for that radius: :class:`cdmp.geometry.sampling3d.GridCover`), except near the problem's
ends: the start and goal are given (free by contract) and may lie closer to a surface than the
margin (a grasp), so at an end a sphere asks only for half the clearance it has there
(``relief``, between 0 and its margin), and for more with the distance from it, the full
margin from ``near`` (max joint distance, rad) on.

A state is clear when every sphere centre is more than its radius + margin from every point.
A motion ``qa -> qb`` is either sampled at ``n = max(2, ceil(max|qb - qa| / resolution) + 1)``
evenly spaced states, its own count (the screening and the tree search's quick test), or
certified (:func:`cloud_motions_certified_nb`: conservative advancement, nothing between
the states it stops at can touch). The kernels stop at the first sphere of a state that
touches a point and at the first such state of a motion; a sphere (or a whole link) whose
cell's distance bound exceeds what it asks for is clear without visiting a point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from cdmp.robots.panda.collision import (
    _coarse_to_fine,
    _sphere_centres,
    _tri_point_dist2,
    _valid_one,
    resolve_nb,
)
from cdmp.robots.panda.kinematics import link_frames_nb
from cdmp.robots.panda.speeds import _disp, _lasts, motion_growth_nb, speeds_at_nb


@dataclass(frozen=True)
class PointGrid:
    """Points ``(M, 3)`` bucketed in cubic cells of side ``cell`` over their bounding box:
    the points of cell ``c`` (flat index) are ``points[start[c]:start[c + 1]]``;
    ``clear[c]`` is a lower bound of the distance from anywhere in cell ``c`` to the points
    (the distance between cell centres to the nearest occupied cell, less a cell's
    diagonal), so a ball that fits in it is settled without visiting a point."""

    points: np.ndarray  # (M, 3), sorted by cell
    start: np.ndarray  # (C + 1,) int64
    lo: np.ndarray  # (3,) the grid's corner
    dims: np.ndarray  # (3,) int64 cells per axis
    cell: float
    clear: np.ndarray  # (C,) m
    order: np.ndarray | None = None  # (M,) int64: ``points = input[order]``

    @staticmethod
    def build(points: np.ndarray, cell: float = 0.04) -> PointGrid:
        """The grid of ``points (M, 3)`` (one pass to bucket them, a counting sort, an exact
        distance transform of the occupied cells; in numba: :meth:`build_reference` is the
        same in numpy and scipy)."""
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if not len(pts):
            return PointGrid._empty(pts, cell)
        out, start, lo, dims, clear, order = _grid_build_nb(pts, float(cell))
        return PointGrid(out, start, lo, dims, float(cell), clear, order)

    @staticmethod
    def build_reference(points: np.ndarray, cell: float = 0.04) -> PointGrid:
        """:meth:`build` in numpy and scipy (the slow reference the tests hold it to)."""
        from scipy.ndimage import distance_transform_edt

        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if not len(pts):
            return PointGrid._empty(pts, cell)
        lo = pts.min(axis=0)
        dims = np.maximum(1, np.ceil((pts.max(axis=0) - lo) / cell).astype(np.int64) + 1)
        ijk = np.minimum(((pts - lo) / cell).astype(np.int64), dims - 1)
        flat = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
        order = np.argsort(flat, kind="stable")
        counts = np.bincount(flat, minlength=int(dims.prod()))
        start = np.zeros(len(counts) + 1, np.int64)
        np.cumsum(counts, out=start[1:])
        edt = distance_transform_edt(counts.reshape(tuple(dims)) == 0) * cell
        clear = (edt - cell * np.sqrt(3.0)).ravel()
        return PointGrid(pts[order], start, lo, dims, float(cell), clear, order)

    @staticmethod
    def _empty(pts: np.ndarray, cell: float) -> PointGrid:
        return PointGrid(pts, np.zeros(2, np.int64), np.zeros(3), np.ones(3, np.int64), cell,
                         np.full(1, np.inf), np.zeros(0, np.int64))  # fmt: skip

    def arrays(self) -> tuple:
        return self.points, self.start, self.lo, self.dims, self.cell, self.clear


_FAR = 1e30  # a squared distance no cell has (no occupied cell on the line yet)


@nb.njit(cache=True)
def _grid_build_nb(pts, cell):
    """:meth:`PointGrid.build`'s arrays ``(points sorted by cell, start, lo, dims, clear,
    order)``."""
    n = pts.shape[0]
    lo = pts[0].copy()
    hi = pts[0].copy()
    for i in range(n):
        for a in range(3):
            lo[a] = min(lo[a], pts[i, a])
            hi[a] = max(hi[a], pts[i, a])
    dims = np.empty(3, np.int64)
    for a in range(3):
        dims[a] = max(1, int(np.ceil((hi[a] - lo[a]) / cell)) + 1)
    cells = dims[0] * dims[1] * dims[2]
    flat = np.empty(n, np.int64)
    start = np.zeros(cells + 1, np.int64)
    for i in range(n):
        c = 0
        for a in range(3):
            c = c * dims[a] + min(int((pts[i, a] - lo[a]) / cell), dims[a] - 1)
        flat[i] = c
        start[c + 1] += 1
    for c in range(cells):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    out = np.empty_like(pts)
    order = np.empty(n, np.int64)
    for i in range(n):  # a stable counting sort
        c = flat[i]
        for k in range(3):
            out[fill[c], k] = pts[i, k]
        order[fill[c]] = i
        fill[c] += 1
    # squared distance (in cells) from each cell to the nearest occupied one, one axis at a
    # time (Felzenszwalb and Huttenlocher's lower envelope of parabolas)
    d2 = np.empty(cells)
    for c in range(cells):
        d2[c] = 0.0 if start[c + 1] > start[c] else _FAR
    _edt_nb(d2, dims[0], dims[1], dims[2])
    clear = np.empty(cells)
    diag = cell * np.sqrt(3.0)
    for c in range(cells):
        clear[c] = np.sqrt(d2[c]) * cell - diag
    return out, start, lo, dims, clear, order


@nb.njit(cache=True, parallel=True)
def _edt_nb(d2, n0, n1, n2):
    """The exact squared distance transform of ``d2`` (a C-ordered ``(n0, n1, n2)`` grid,
    flat; 0 at sites, :data:`_FAR` elsewhere) in place, one axis at a time; the lines of each
    pass shared among numba's threads (each line is computed as in one thread)."""
    longest = max(n0, max(n1, n2))
    for i in nb.prange(n0):  # along the last axis (contiguous)
        f, g, z = np.empty(longest), np.empty(longest), np.empty(longest + 1)
        v, a = np.empty(longest, np.int64), np.empty(longest, np.int64)
        for j in range(n1):
            _line(d2, (i * n1 + j) * n2, 1, n2, f, g, v, z, a)
    for i in nb.prange(n0):  # along the middle axis
        f, g, z = np.empty(longest), np.empty(longest), np.empty(longest + 1)
        v, a = np.empty(longest, np.int64), np.empty(longest, np.int64)
        for k in range(n2):
            _line(d2, i * n1 * n2 + k, n2, n1, f, g, v, z, a)
    for j in nb.prange(n1):  # along the first axis
        f, g, z = np.empty(longest), np.empty(longest), np.empty(longest + 1)
        v, a = np.empty(longest, np.int64), np.empty(longest, np.int64)
        for k in range(n2):
            _line(d2, j * n2 + k, n1 * n2, n0, f, g, v, z, a)


@nb.njit(cache=True, inline="always")
def _line(d2, base, step, m, f, g, v, z, a):
    """The distance transform of one line of ``d2``: ``m`` cells ``step`` apart from ``base``
    (``a``: scratch for the nearest sites, not wanted here)."""
    for q in range(m):
        f[q] = d2[base + q * step]
    _envelope(f, m, g, v, z, a)
    for q in range(m):
        d2[base + q * step] = g[q]


@nb.njit(cache=True, inline="always")
def _envelope(f, m, g, v, z, arg):
    """``g[q] = min_p (q - p)^2 + f[p]`` over ``p < m`` (f finite, _FAR where unset), and
    ``arg[q]`` that ``p``."""
    k = 0
    v[0] = 0
    z[0] = -np.inf
    z[1] = np.inf
    for q in range(1, m):
        p = v[k]
        s = ((f[q] + q * q) - (f[p] + p * p)) / (2.0 * (q - p))
        while s <= z[k]:  # never at k = 0: z[0] is -inf and s finite
            k -= 1
            p = v[k]
            s = ((f[q] + q * q) - (f[p] + p * p)) / (2.0 * (q - p))
        k += 1
        v[k] = q
        z[k] = s
        z[k + 1] = np.inf
    k = 0
    for q in range(m):
        while z[k + 1] < q:
            k += 1
        p = v[k]
        g[q] = (q - p) * (q - p) + f[p]
        arg[q] = p


@nb.njit(cache=True, inline="always")
def _cells_within(x, y, z, rad, lo, dims, cell):
    """The grid's cell index ranges (inclusive, clipped) that hold every point within
    ``rad`` of ``(x, y, z)`` -> ``(i0, i1, j0, j1, k0, k1)``."""
    return (max(0, int(np.floor((x - rad - lo[0]) / cell))),
            min(dims[0] - 1, int(np.floor((x + rad - lo[0]) / cell))),
            max(0, int(np.floor((y - rad - lo[1]) / cell))),
            min(dims[1] - 1, int(np.floor((y + rad - lo[1]) / cell))),
            max(0, int(np.floor((z - rad - lo[2]) / cell))),
            min(dims[2] - 1, int(np.floor((z + rad - lo[2]) / cell))))  # fmt: skip


@nb.njit(cache=True, inline="always")
def _nearest2(x, y, z, rad, points, start, lo, dims, cell, enough2) -> float:
    """The least squared distance from ``(x, y, z)`` to the points of the cells within
    ``rad`` of it (inf when there are none); it stops at the first within ``enough2``."""
    best = np.inf
    i0, i1, j0, j1, k0, k1 = _cells_within(x, y, z, rad, lo, dims, cell)
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            base = (i * dims[1] + j) * dims[2]
            for c in range(base + k0, base + k1 + 1):
                for p in range(start[c], start[c + 1]):
                    dx = points[p, 0] - x
                    dy = points[p, 1] - y
                    dz = points[p, 2] - z
                    d2 = dx * dx + dy * dy + dz * dz
                    if d2 < best:
                        if d2 <= enough2:
                            return d2
                        best = d2
    return best


@nb.njit(cache=True, inline="always")
def _bound(x, y, z, lo, dims, cell, clear) -> float:
    """A lower bound of the distance from ``(x, y, z)`` to the points: its cell's ``clear``
    in the grid, the distance to the grid's box outside it."""
    ci, cj, ck = (int(np.floor((x - lo[0]) / cell)), int(np.floor((y - lo[1]) / cell)),
                  int(np.floor((z - lo[2]) / cell)))  # fmt: skip
    if 0 <= ci < dims[0] and 0 <= cj < dims[1] and 0 <= ck < dims[2]:
        return clear[(ci * dims[1] + cj) * dims[2] + ck]
    gx = max(0.0, lo[0] - x, x - (lo[0] + dims[0] * cell))
    gy = max(0.0, lo[1] - y, y - (lo[1] + dims[1] * cell))
    gz = max(0.0, lo[2] - z, z - (lo[2] + dims[2] * cell))
    return np.sqrt(gx * gx + gy * gy + gz * gz)


@nb.njit(cache=True)
def _touches(x, y, z, rad, points, start, lo, dims, cell, clear) -> bool:
    """Whether any point lies within ``rad`` of ``(x, y, z)``."""
    if _bound(x, y, z, lo, dims, cell, clear) > rad:
        return False
    r2 = rad * rad
    return _nearest2(x, y, z, rad, points, start, lo, dims, cell, r2) <= r2


@nb.njit(cache=True)
def _margins(q, margin, ends, relief, near, out):
    """Each sphere's margin ``out (S,)`` at ``q``: ``margin (S,)``, less near an end (module
    docstring)."""
    out[:] = margin
    for e in range(ends.shape[0]):
        d = 0.0
        for j in range(q.shape[0]):
            d = max(d, abs(q[j] - ends[e, j]))
        if d < near:  # the relief tapers from the end's clearance there to the margin
            w = d / near
            for s in range(out.shape[0]):
                out[s] = min(out[s], (1.0 - w) * relief[e, s] + w * margin[s])


@nb.njit(cache=True, inline="always")
def _placed(f, v):
    """A link-frame point ``v[:3]`` placed by the link's frame ``f (3, 4)`` -> world x, y, z."""
    x, y, z = v[0], v[1], v[2]
    return (f[0, 0] * x + f[0, 1] * y + f[0, 2] * z + f[0, 3],
            f[1, 0] * x + f[1, 1] * y + f[1, 2] * z + f[1, 3],
            f[2, 0] * x + f[2, 1] * y + f[2, 2] * z + f[2, 3])  # fmt: skip


@nb.njit(cache=True, inline="always")
def _link_gap(f, ball, s_link, k, margins, lo, dims, cell, clear):
    """Sphere ``k``'s link (frame ``f``, bounding ball ``ball (4,)``; spheres sorted by link):
    one past its last sphere, and a lower bound of every one of its spheres' clearance above
    its radius + margin (the ball's, less the largest margin)."""
    k1, m = k, 0.0
    while k1 < s_link.shape[0] and s_link[k1] == s_link[k]:
        m = max(m, margins[k1])
        k1 += 1
    bx, by, bz = _placed(f, ball)
    return k1, _bound(bx, by, bz, lo, dims, cell, clear) - ball[3] - m


# the angles at which a wedge's planes are tried against a hull's vertices (the exact best
# is sought for triangles): any plane of the arc supports the obstacle, so each is a bound
ARC = np.linspace(0.0, 0.5 * np.pi, 7)


@nb.njit(cache=True, inline="always")
def _arc_best(a, b):
    """``max over t in [0, pi/2] of a cos t + b sin t``: how far a point lies beyond the best
    plane of a wedge whose two (orthogonal) faces it lies ``a`` and ``b`` beyond."""
    if a > 0.0 and b > 0.0:
        return np.sqrt(a * a + b * b)
    return max(a, b)


@nb.njit(cache=True)
def _arc_sep3(w, gx, gy, gz, n1, n2):
    """The exact clearance of triangle ``w (3, 3)`` beyond the best plane through ``g`` of the
    wedge of unit normals ``n1 ⟂ n2``: ``max over t of min over its vertices of n(t) . (v -
    g)``, ``n(t) = n1 cos t + n2 sin t``, ``t in [0, pi/2]``; the optimum is at an end of the
    arc, where two vertices' terms cross, or at one's peak. Where positive, the triangle's
    distance from the wedge (so from the obstacle it holds)."""
    a = np.empty(3)
    b = np.empty(3)
    for v in range(3):
        x, y, z = w[v, 0] - gx, w[v, 1] - gy, w[v, 2] - gz
        a[v] = n1[0] * x + n1[1] * y + n1[2] * z
        b[v] = n2[0] * x + n2[1] * y + n2[2] * z
    best = max(min(a[0], a[1], a[2]), min(b[0], b[1], b[2]))
    for v in range(6):
        if v < 3:  # vertex v's peak
            if not (a[v] > 0.0 and b[v] > 0.0):
                continue
            t = np.arctan2(b[v], a[v])
        else:  # where the terms of the other two vertices cross
            i, j = (v - 3 + 1) % 3, (v - 3 + 2) % 3
            t = np.arctan2(a[i] - a[j], b[j] - b[i])
            if t < 0.0:
                t += np.pi
            if t > 0.5 * np.pi:
                continue
        c, sn = np.cos(t), np.sin(t)
        best = max(best, min(a[0] * c + b[0] * sn, a[1] * c + b[1] * sn, a[2] * c + b[2] * sn))
    return best


@nb.njit(cache=True)
def _cell_sep3(w, gx, gy, gz, nrm, ax, hu, hv, need):
    """``min over triangle w (3, 3) of max(|h|, |a| - hu, |b| - hv)``, ``(h, a, b)`` a point's
    coordinates from ``g`` along the cell's normal ``nrm`` and unit edges ``ax (2, 3)``: a
    lower bound of the triangle's distance from the cell (the rectangle ``|a| <= hu, |b| <=
    hv`` of the face) and 1-Lipschitz in the triangle's motion. Exact, by separating axes:
    the points where that max is at most ``t`` are the box of half-edges ``(t, hu + t, hv +
    t)``, which an axis ``v`` separates from the triangle while ``t`` is below the gap at 0
    over ``|v|_1``; the 13 axes of a box and a triangle. Stops once past ``need``."""
    p = np.empty((3, 3))
    for k in range(3):
        x, y, z = w[k, 0] - gx, w[k, 1] - gy, w[k, 2] - gz
        p[k, 0] = nrm[0] * x + nrm[1] * y + nrm[2] * z
        p[k, 1] = ax[0, 0] * x + ax[0, 1] * y + ax[0, 2] * z
        p[k, 2] = ax[1, 0] * x + ax[1, 1] * y + ax[1, 2] * z
    ext0, ext1, ext2 = 0.0, hu, hv
    best = -np.inf
    for c in range(3):  # the box's axes
        lo = min(p[0, c], p[1, c], p[2, c])
        hi = max(p[0, c], p[1, c], p[2, c])
        e = ext0 if c == 0 else (ext1 if c == 1 else ext2)
        best = max(best, max(lo, -hi) - e)
    if best >= need:
        return best
    e0 = np.empty((3, 3))  # the triangle's edges
    for k in range(3):
        for c in range(3):
            e0[k, c] = p[(k + 1) % 3, c] - p[k, c]
    for t in range(4):  # its normal, then each box axis crossed with each edge
        for k in range(3 if t > 0 else 1):
            if t == 0:
                v0 = e0[0, 1] * e0[1, 2] - e0[0, 2] * e0[1, 1]
                v1 = e0[0, 2] * e0[1, 0] - e0[0, 0] * e0[1, 2]
                v2 = e0[0, 0] * e0[1, 1] - e0[0, 1] * e0[1, 0]
            elif t == 1:  # (1, 0, 0) x e
                v0, v1, v2 = 0.0, -e0[k, 2], e0[k, 1]
            elif t == 2:  # (0, 1, 0) x e
                v0, v1, v2 = e0[k, 2], 0.0, -e0[k, 0]
            else:  # (0, 0, 1) x e
                v0, v1, v2 = -e0[k, 1], e0[k, 0], 0.0
            norm1 = abs(v0) + abs(v1) + abs(v2)
            if norm1 < 1e-15:
                continue
            q0 = v0 * p[0, 0] + v1 * p[0, 1] + v2 * p[0, 2]
            q1 = v0 * p[1, 0] + v1 * p[1, 1] + v2 * p[1, 2]
            q2 = v0 * p[2, 0] + v1 * p[2, 1] + v2 * p[2, 2]
            rad = abs(v1) * ext1 + abs(v2) * ext2
            gap = max(min(q0, q1, q2), -max(q0, q1, q2)) - rad
            best = max(best, gap / norm1)
            if best >= need:
                return best
    return best


@nb.njit(cache=True)
def _mesh_value(f, k, cx, cy, cz, r, mm, look, points, start, lo, dims, cell, mesh, world):
    """The mesh under sphere ``k`` (link frame ``f``, centre ``c`` placed, radius ``r``)
    against the points that carry their surface patches (``mesh``: ``observe._mesh_arrays``;
    :class:`~cdmp.geometry.sampling3d.SurfacePatches`): a certificate that it keeps ``mm``
    clear of the obstacles, capped at ``look`` (> 0: clear).

    Every surface point of an obstacle lies in the patch of some point ``g``: its flat
    face's cell (a rectangle around ``g``), else the surface within ``rho`` of ``g``; and
    ``g``'s plane ``n . (x - g) = 0`` supports the (convex) obstacle (on a rim, each plane of
    the arc from one face's normal to the other's: the obstacle lies in their wedge). A part
    ``P`` of the mesh is ``mm`` clear of ``g``'s patch if it lies beyond such a plane by more
    than ``mm`` (then beyond the whole obstacle), or more than ``rho + mm`` from ``g``, or,
    for a cell, more than ``mm`` from it (:func:`_cell_sep3`: a bound of that distance). So
    the pair ``(P, g)`` gets the best of those bounds less ``mm``, with ``P`` the sphere
    itself, else the hull of the vertices of the triangles the sphere holds, else each of
    those triangles (the spheres cover the mesh, so a part of the mesh within ``mm`` of an
    obstacle lies in a sphere within ``r + rho + mm`` of some ``g``: the pairs looked at).
    Each bound is of a distance that moves at most as fast as the mesh does, so the least
    of them is a clearance that conservative advancement can spend; points farther than ``r
    + rho + mm + look`` give more than ``look``. (That is about the surfaces: the mesh is
    never wholly inside an obstacle on a path certified from a free start.) ``world``:
    buffers for the hull vertices and triangles placed."""
    normals, kind, axes, half, tris, t_start, t_index, rho, hull, h_start, t_ball = mesh
    w_hull, w_tri, w_ball = world
    reach = r + rho + mm + look
    best = look
    hull_placed = False
    tris_placed = False
    n_t = t_start[k + 1] - t_start[k]
    n_h = h_start[k + 1] - h_start[k]
    i0, i1, j0, j1, k0, k1 = _cells_within(cx, cy, cz, reach, lo, dims, cell)
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            base = (i * dims[1] + j) * dims[2]
            for c in range(base + k0, base + k1 + 1):
                for p in range(start[c], start[c + 1]):
                    kd = kind[p]
                    if kd == 3:  # an edge its faces' cells cover
                        continue
                    gx, gy, gz = points[p, 0], points[p, 1], points[p, 2]
                    dx, dy, dz = cx - gx, cy - gy, cz - gz
                    d = np.sqrt(dx * dx + dy * dy + dz * dz)
                    if d >= reach:
                        continue
                    n0, ax = normals[p], axes[p]
                    hu, hv = half[p, 0], half[p, 1]
                    hn = n0[0] * dx + n0[1] * dy + n0[2] * dz
                    if kd == 1:  # the sphere from the cell
                        ha = abs(ax[0, 0] * dx + ax[0, 1] * dy + ax[0, 2] * dz) - hu
                        hb = abs(ax[1, 0] * dx + ax[1, 1] * dy + ax[1, 2] * dz) - hv
                        v = max(abs(hn), ha, hb) - r - mm
                    elif kd == 2:  # beyond the best plane of the arc
                        v = (
                            _arc_best(
                                ax[0, 0] * dx + ax[0, 1] * dy + ax[0, 2] * dz,
                                ax[1, 0] * dx + ax[1, 1] * dy + ax[1, 2] * dz,
                            )
                            - r
                            - mm
                        )
                    else:
                        v = hn - r - mm
                    v = max(v, d - r - rho - mm)
                    if v >= best:
                        continue
                    if not hull_placed:
                        for m in range(n_h):
                            hx, hy, hz = _placed(f, hull[h_start[k] + m])
                            w_hull[m, 0], w_hull[m, 1], w_hull[m, 2] = hx, hy, hz
                        hull_placed = True
                    if kd == 1:  # the hull along the cell's three axes
                        for q in range(3):
                            e = n0 if q == 0 else ax[q - 1]
                            ext = 0.0 if q == 0 else (hu if q == 1 else hv)
                            plo, phi = np.inf, -np.inf
                            for m in range(n_h):
                                t = (e[0] * (w_hull[m, 0] - gx) + e[1] * (w_hull[m, 1] - gy)
                                     + e[2] * (w_hull[m, 2] - gz))  # fmt: skip
                                plo, phi = min(plo, t), max(phi, t)
                            v = max(v, max(plo, -phi) - ext - mm)
                    else:
                        for q in range(ARC.shape[0] if kd == 2 else 1):  # beyond a plane
                            if kd == 2:
                                ct, st = np.cos(ARC[q]), np.sin(ARC[q])
                                nx = ct * ax[0, 0] + st * ax[1, 0]
                                ny = ct * ax[0, 1] + st * ax[1, 1]
                                nz = ct * ax[0, 2] + st * ax[1, 2]
                            else:
                                nx, ny, nz = n0[0], n0[1], n0[2]
                            pl = np.inf
                            for m in range(n_h):
                                pl = min(pl, nx * (w_hull[m, 0] - gx) + ny * (w_hull[m, 1] - gy)
                                         + nz * (w_hull[m, 2] - gz))  # fmt: skip
                            v = max(v, pl - mm)
                    if v >= best:
                        continue
                    # the hull's distance from g, at least its extent along g -> c
                    sep = np.inf
                    ux, uy, uz = dx / max(d, 1e-12), dy / max(d, 1e-12), dz / max(d, 1e-12)
                    for m in range(n_h):
                        sep = min(sep, ux * (w_hull[m, 0] - gx) + uy * (w_hull[m, 1] - gy)
                                  + uz * (w_hull[m, 2] - gz))  # fmt: skip
                    v = max(v, sep - rho - mm)
                    if v >= best:
                        continue
                    if not tris_placed:  # the sphere's triangles, placed once per call
                        for m in range(n_t):
                            t = tris[t_index[t_start[k] + m]]
                            for a in range(3):
                                w_tri[m, a, 0], w_tri[m, a, 1], w_tri[m, a, 2] = _placed(f, t[a])
                            tb = t_ball[t_index[t_start[k] + m]]
                            w_ball[m, 0], w_ball[m, 1], w_ball[m, 2] = _placed(f, tb)
                            w_ball[m, 3] = tb[3]
                        tris_placed = True
                    low = np.inf  # the least over the triangles, while it can matter
                    for m in range(n_t):
                        bx, by, bz = w_ball[m, 0] - gx, w_ball[m, 1] - gy, w_ball[m, 2] - gz
                        far = np.sqrt(bx * bx + by * by + bz * bz) - w_ball[m, 3] - rho - mm
                        top = min(best, low)
                        if far >= top:
                            continue  # its bounding ball is far enough: so is the triangle
                        w = w_tri[m]
                        if kd == 1:
                            tp = _cell_sep3(w, gx, gy, gz, n0, ax, hu, hv, top + mm)
                        elif kd == 2:  # beyond the best plane of the arc
                            tp = _arc_sep3(w, gx, gy, gz, ax[0], ax[1])
                        else:
                            tp = min(n0[0] * (w[0, 0] - gx) + n0[1] * (w[0, 1] - gy)
                                     + n0[2] * (w[0, 2] - gz),
                                     n0[0] * (w[1, 0] - gx) + n0[1] * (w[1, 1] - gy)
                                     + n0[2] * (w[1, 2] - gz),
                                     n0[0] * (w[2, 0] - gx) + n0[1] * (w[2, 1] - gy)
                                     + n0[2] * (w[2, 2] - gz))  # fmt: skip
                        tp -= mm
                        if tp >= top:
                            continue
                        tv = max(tp, np.sqrt(_tri_point_dist2(w, gx, gy, gz)) - rho - mm)
                        if tv < low:
                            low = tv
                            if low <= v:
                                break
                    v = max(v, low)
                    if v < best:
                        best = v
                        if best <= 0.0:
                            return best
    return best


@nb.njit(cache=True)
def _state_clear(q, kin, s_link, s_local, balls, margins, grid, frames) -> bool:
    """Every sphere of ``q`` more than its radius + ``margins[:S]`` from the points, or,
    where one is not and the grid has a mesh layer, the mesh it holds ``margins[S + s]``
    clear of the obstacles by :func:`_mesh_value`; a link whose bounding ball ``balls[link]
    (4,)`` (link frame) is clear of the points everywhere settles its spheres at once
    (spheres sorted by link)."""
    origin, parent, joint, kind, axis, scale, offset = kin
    points, start, lo, dims, cell, clear, mesh, world = grid
    link_frames_nb(q, origin, parent, joint, kind, axis, scale, offset, frames)
    k, n = 0, s_link.shape[0]
    on = mesh[0].shape[0] > 0
    while k < n:
        li = s_link[k]
        f = frames[li]
        k1, c = _link_gap(f, balls[li], s_link, k, margins, lo, dims, cell, clear)
        if c <= 0.0:
            for s in range(k, k1):
                cx, cy, cz = _placed(f, s_local[s])
                if _touches(cx, cy, cz, s_local[s, 3] + margins[s], points, start, lo, dims,
                            cell, clear):  # fmt: skip
                    if not on or _mesh_value(f, s, cx, cy, cz, s_local[s, 3], margins[n + s],
                                             1e-12, points, start, lo, dims, cell, mesh,
                                             world) <= 0.0:  # fmt: skip
                        return False
        k = k1
    return True


@nb.njit(cache=True)
def cloud_states_clear_nb(q, kin, s_link, s_local, balls, margin, grid, n_links, ends, relief,
                          near):  # fmt: skip
    """``q (N, dof)`` -> ``(N,)``: every sphere more than radius + its margin from the points
    (``ends (E, dof)``, ``relief (E, S)``: module docstring)."""
    frames = np.empty((n_links, 3, 4))
    margins = np.empty(margin.shape[0])
    out = np.empty(q.shape[0], dtype=np.bool_)
    for i in range(q.shape[0]):
        _margins(q[i], margin, ends, relief, near, margins)
        out[i] = _state_clear(q[i], kin, s_link, s_local, balls, margins, grid, frames)
    return out


@nb.njit(cache=True)
def sphere_clearances_nb(q, kin, s_link, s_local, cap, grid, n_links):
    """``q (dof,)`` -> each sphere's clearance ``(S,)`` (distance to the nearest point less
    its radius), at most ``cap``."""
    origin, parent, joint, kind, axis, scale, offset = kin
    points, start, lo, dims, cell, clear, mesh, world = grid
    frames = np.empty((n_links, 3, 4))
    centres = np.empty((s_link.shape[0], 3))
    _sphere_centres(q, origin, parent, joint, kind, axis, scale, offset, s_link, s_local,
                    frames, centres)  # fmt: skip
    out = np.full(s_link.shape[0], cap)
    for s in range(centres.shape[0]):
        r = s_local[s, 3]
        d2 = _nearest2(centres[s, 0], centres[s, 1], centres[s, 2], r + cap, points, start, lo,
                       dims, cell, -1.0)  # fmt: skip
        out[s] = min(cap, np.sqrt(d2) - r)
    return out


@nb.njit(cache=True)
def mesh_clearances_nb(q, kin, s_link, s_local, cap, grid, n_links):
    """``q (dof,)`` -> each sphere's mesh certificate ``(S,)`` (:func:`_mesh_value` with no
    margin), at most ``cap``; ``cap`` for every sphere when the grid has no mesh layer."""
    return mesh_values_nb(q, kin, s_link, s_local, np.zeros(s_link.shape[0]), cap, grid,
                          n_links)  # fmt: skip


@nb.njit(cache=True)
def mesh_values_nb(q, kin, s_link, s_local, mm, look, grid, n_links):
    """``q (dof,)`` -> each sphere's :func:`_mesh_value` ``(S,)`` with its own margin ``mm
    (S,)``, at most ``look``; ``look`` for every sphere when the grid has no mesh layer."""
    origin, parent, joint, kind, axis, scale, offset = kin
    points, start, lo, dims, cell, clear, mesh, world = grid
    frames = np.empty((n_links, 3, 4))
    link_frames_nb(q, origin, parent, joint, kind, axis, scale, offset, frames)
    out = np.full(s_link.shape[0], look)
    if mesh[0].shape[0] == 0:
        return out
    for s in range(s_link.shape[0]):
        f = frames[s_link[s]]
        cx, cy, cz = _placed(f, s_local[s])
        out[s] = min(look, _mesh_value(f, s, cx, cy, cz, s_local[s, 3], mm[s], look, points,
                                       start, lo, dims, cell, mesh, world))  # fmt: skip
    return out


@nb.njit(cache=True, inline="always")
def _count(d, resolution) -> int:
    """The samples of a motion ``d`` rad long (largest joint), ends included."""
    return max(2, int(np.ceil(d / resolution)) + 1)


@nb.njit(cache=True)
def motion_samples(qa, qb, resolution):
    """Per motion, its sample count ``(N,)``: ``max(2, ceil(max|qb - qa| / resolution) + 1)``."""
    n = np.empty(qa.shape[0], dtype=np.int64)
    for i in range(qa.shape[0]):
        d = 0.0
        for j in range(qa.shape[1]):
            d = max(d, abs(qb[i, j] - qa[i, j]))
        n[i] = _count(d, resolution)
    return n


@nb.njit(cache=True)
def cloud_paths_clear_nb(trajs, counts, kin, s_link, s_local, balls, margin, grid, n_links,
                         ends, relief, near):  # fmt: skip
    """Plans ``trajs (M, H, dof)``, motion ``i`` of plan ``m`` sampled at ``counts[m, i]``
    evenly spaced states (ends included) -> ``(M, H - 1)``: every sample of the motion clear
    of the points. The same answer as checking each motion's samples apart, with each state
    checked once (it ends one motion and starts the next), and a motion's interior only when
    both its ends are clear."""
    m_, h, dof = trajs.shape
    frames = np.empty((n_links, 3, 4))
    margins = np.empty(margin.shape[0])
    q = np.empty(dof)
    out = np.zeros((m_, h - 1), dtype=np.bool_)
    for m in range(m_):
        _margins(trajs[m, 0], margin, ends, relief, near, margins)
        ok_a = _state_clear(trajs[m, 0], kin, s_link, s_local, balls, margins, grid, frames)
        for i in range(h - 1):
            qa, qb = trajs[m, i], trajs[m, i + 1]
            _margins(qb, margin, ends, relief, near, margins)
            ok_b = _state_clear(qb, kin, s_link, s_local, balls, margins, grid, frames)
            ok = ok_a and ok_b
            n = counts[m, i]
            k = 1
            while ok and k < n - 1:
                t = k / (n - 1)
                for j in range(dof):
                    q[j] = (1.0 - t) * qa[j] + t * qb[j]
                _margins(q, margin, ends, relief, near, margins)
                ok = _state_clear(q, kin, s_link, s_local, balls, margins, grid, frames)
                k += 1
            out[m, i] = ok
            ok_a = ok_b
    return out


@nb.njit(cache=True)
def cloud_sampled_motions_nb(qa, qb, resolution, kin, s_link, s_local, balls, margin, grid,
                             n_links, ends, relief, near, own):  # fmt: skip
    """Motions ``qa[i] -> qb[i] (N, dof)`` -> ``(N,)``: at each of the motion's own
    :func:`motion_samples` evenly spaced states, clear of the points and valid under the
    robot's own state check (``own``: the argument tuple of
    :func:`cdmp.robots.panda.collision.states_valid_nb` less the states, an empty scene),
    in one call: what a tree search asks thousands of times, one motion at a time. The
    samples are visited ends first, then coarse to fine (a colliding motion, most of what a
    tree search asks, is refused early; a free one still has every sample checked once)."""
    dof = qa.shape[1]
    frames = np.empty((n_links, 3, 4))
    w = np.empty((own[7].shape[0], 3))
    lb = np.empty((n_links, 3))
    margins = np.empty(margin.shape[0])
    q = np.empty(dof)
    out = np.ones(qa.shape[0], dtype=np.bool_)
    for i in range(qa.shape[0]):
        d = 0.0
        for j in range(dof):
            d = max(d, abs(qb[i, j] - qa[i, j]))
        n = _count(d, resolution)
        order = _coarse_to_fine(n - 1)
        for k in range(n):
            t = order[k] / (n - 1)
            for j in range(dof):
                q[j] = (1.0 - t) * qa[i, j] + t * qb[i, j]
            _margins(q, margin, ends, relief, near, margins)
            if not (_state_clear(q, kin, s_link, s_local, balls, margins, grid, frames)
                    and _valid_one(q, *own, frames, w, lb)):  # fmt: skip
                out[i] = False
                break
    return out


@nb.njit(cache=True)
def cloud_motion_resolve_nb(qa, qb, resolution, first, kin, s_link, s_local, balls, margin,
                            grid, n_links, ends, relief, near, own, res, q):  # fmt: skip
    """One motion ``qa -> qb (dof,)`` as :func:`cloud_sampled_motions_nb` samples it, for a
    robot whose spheres are confirmed exactly (MoveIt's Panda), from sample ``first`` on:
    each sample clear of the points, then the spheres' own check (``own``), and where they
    flag, the distance tables and triangles (:func:`~cdmp.robots.panda.collision.resolve_nb`,
    ``res``: its arguments less the state). The samples are visited in the order of
    :func:`~cdmp.robots.panda.collision._coarse_to_fine` (ends first, then halving strides),
    and ``k`` is a place in that order. -> ``(0, -1)`` valid, ``(1, k)`` invalid at the
    ``k``-th sample visited, ``(2, k)``: that sample (left in ``q`` and ``res``'s buffers)
    needs the exact check; call again with ``first = k + 1`` when it is free."""
    dof = qa.shape[0]
    frames = np.empty((n_links, 3, 4))
    w = np.empty((own[7].shape[0], 3))
    lb = np.empty((n_links, 3))
    margins = np.empty(margin.shape[0])
    lo, hi = own[16], own[17]
    d = 0.0
    for j in range(dof):
        d = max(d, abs(qb[j] - qa[j]))
    n = _count(d, resolution)
    order = _coarse_to_fine(n - 1)
    for k in range(first, n):
        t = order[k] / (n - 1)
        for j in range(dof):
            q[j] = (1.0 - t) * qa[j] + t * qb[j]
        _margins(q, margin, ends, relief, near, margins)
        if not _state_clear(q, kin, s_link, s_local, balls, margins, grid, frames):
            return 1, k
        if _valid_one(q, *own, frames, w, lb):
            continue
        for j in range(dof):
            if q[j] < lo[j] or q[j] > hi[j]:
                return 1, k
        code = resolve_nb(q, *res)
        if code != 0:
            return code, k
    return 0, -1


@nb.njit(cache=True, inline="always")
def _clear_on(qa, dq, t, q, args) -> bool:
    """The state ``qa + t dq`` (written to ``q``) clear of the points."""
    margin, ends, relief, near, margins, kin, s_link, s_local, balls, grid, frames = args
    for j in range(q.shape[0]):
        q[j] = qa[j] + t * dq[j]
    _margins(q, margin, ends, relief, near, margins)
    return _state_clear(q, kin, s_link, s_local, balls, margins, grid, frames)


# m: the most a mesh certificate is asked to prove in one step of an advancement (a larger
# one visits more points and triangles for a step that near contact is short anyway)
MESH_LOOK = 0.01


@nb.njit(cache=True)
def local_speeds_nb(q, dq, kin, s_link, s_local, chain, turn, frames, centres, v0, link_v0,
                    link_m0):  # fmt: skip
    """:func:`~cdmp.robots.panda.speeds.speeds_at_nb` at ``q (dof,)``, placing ``frames``
    and the spheres' ``centres (S, 3)`` there first."""
    origin, parent, joint, kind, axis, scale, offset = kin
    _sphere_centres(q, origin, parent, joint, kind, axis, scale, offset, s_link, s_local,
                    frames, centres)  # fmt: skip
    speeds_at_nb(frames, centres, dq, kin, s_link, s_local, chain, turn, v0, link_v0, link_m0)


@nb.njit(cache=True)
def _advance(q, dq, sp, kin, s_link, s_local, balls, chain, margins, grid, frames,
             cap) -> float:  # fmt: skip
    """How far a straight motion may go from ``q`` along ``dq`` (a share of ``dq``, at most
    ``cap``) with every sphere certainly more than its radius + margin from the points. A
    sphere closes on them at most as fast as its centre moves plus its margin grows away
    from an end: at most ``speed[s]`` per unit of the motion in any configuration (its
    joints' reach), and at a speed taken at ``q`` (:func:`local_speeds_nb`) that grows at
    most at ``v1[s]``; a clearance ``c`` lasts as long as either bound allows
    (:func:`_lasts`). Where that is not enough and the grid has a mesh layer, the sphere's
    mesh certificate (:func:`_mesh_value`) lasts its value at the speed of its link's mesh
    (``mspeed[s]``; at ``q``: ``link_m0``, growing at ``link_v1r``, plus the margin's
    growth ``mgrow[s]``), whichever lasts longer. ``sp``: ``(speed, mspeed, link_speed, v0,
    link_v0, link_m0, v1, link_v1, link_v1r, grow, mgrow, link_grow, turn, centres)``,
    ``grow`` and ``mgrow`` per unit of the motion. ``-1.0`` when a sphere touches at ``q``
    (and its mesh is not certified clear)."""
    (speed, mspeed, link_speed, v0, link_v0, link_m0, v1, link_v1, link_v1r, grow, mgrow,
     link_grow, turn, centres) = sp  # fmt: skip
    points, start, lo, dims, cell, clear, mesh, world = grid
    local_speeds_nb(q, dq, kin, s_link, s_local, chain, turn, frames, centres, v0, link_v0,
                    link_m0)  # fmt: skip
    on = mesh[0].shape[0] > 0
    ds = cap
    k, n = 0, s_link.shape[0]
    while k < n:
        li = s_link[k]
        f = frames[li]
        k1, c = _link_gap(f, balls[li], s_link, k, margins, lo, dims, cell, clear)
        lg, l0, l1 = link_speed[li], link_v0[li] + link_grow[li], link_v1[li]
        if c > 0.0 and c >= _disp(lg, l0, l1, ds):
            k = k1
            continue  # the whole link stays clear for the rest of the step
        for s in range(k, k1):
            cx, cy, cz = centres[s, 0], centres[s, 1], centres[s, 2]
            req = s_local[s, 3] + margins[s]
            sg, s0, s1 = speed[s], v0[s] + grow[s], v1[s]
            c = _bound(cx, cy, cz, lo, dims, cell, clear) - req
            if c <= 0.0 or c < _disp(sg, s0, s1, ds):  # the cell's bound is not enough
                look = req + _disp(sg, s0, s1, ds)  # points farther cannot shorten the step
                d2 = _nearest2(cx, cy, cz, look, points, start, lo, dims, cell, req * req)
                if d2 > req * req:
                    dist = np.sqrt(d2)
                    if dist >= look:
                        continue  # nothing within reach of this step
                    c = dist - req
                else:
                    c = -1.0  # the sphere touches: only its mesh can pass it
            if c >= _disp(sg, s0, s1, ds):
                continue
            step = _lasts(c, sg, s0, s1) if c > 0.0 else -1.0
            if on:  # the mesh it holds may last longer
                mg, m0, m1 = mspeed[s], link_m0[li] + mgrow[s], link_v1r[li]
                need = _disp(mg, m0, m1, ds)
                v = _mesh_value(f, s, cx, cy, cz, s_local[s, 3], margins[n + s],
                                min(need, MESH_LOOK), points, start, lo, dims, cell, mesh,
                                world)  # fmt: skip
                if v >= need:  # the whole step (not its rounding in _lasts: the last step
                    continue  # of a motion would fall short of its end by an ulp)
                if v > 0.0:
                    step = max(step, _lasts(v, mg, m0, m1))
            if step <= 0.0:
                return -1.0
            if step < ds:
                ds = step
        k = k1
    return ds


@nb.njit(cache=True)
def cloud_motions_certified_nb(qa, qb, kin, s_link, s_local, balls, margin, grid, n_links, ends,
                               relief, near, reach, link_reach, chain, below, below_r,
                               min_step, resolution, budget, used):  # fmt: skip
    """Straight motions ``qa[i] -> qb[i] (N, dof)`` certified clear of the points by
    conservative advancement -> ``(N,)`` bool: from each state the motion advances as far
    as the spheres' clearance certainly lasts (:func:`_advance`), so nothing between the
    states it stops at comes within radius + margin of a point; it fails where a sphere
    touches, or where the advance falls below ``min_step`` rad (largest joint), a graze that
    close. ``margin (2S,)``, ``relief (E, 2S)``: the spheres' then the mesh layer's; ``reach
    (S, dof)``: how far each sphere moves per radian of each joint in any configuration;
    ``link_reach (L, dof)``: each link's mesh points (for the mesh layer); ``chain (S,
    C)``, ``below``, ``below_r (S, C, dof)``:
    :attr:`~cdmp.robots.panda.collision.PandaModel.chain_reach` (of the centres, and of
    every point of the spheres), for the speeds taken at each state. A motion is first
    sampled at ``resolution`` (rad), coarse to fine: one that touches at a sample fails at
    once (advancement could not pass it either, only slower). ``budget``: the advances the
    whole call may take (a graze along a motion's length takes hundreds, each visiting many
    points); a motion the budget ends on, and every one after it, is not certified and is
    marked undecided. ``used (N,)`` receives each motion's advances (0 where a sample
    failed; -1: undecided)."""
    dof = qa.shape[1]
    n_s = s_link.shape[0]
    frames = np.empty((n_links, 3, 4))
    margins = np.empty(margin.shape[0])
    speed = np.empty(n_s)
    mspeed = np.empty(n_s)
    link_speed = np.empty(n_links)
    mesh_speed = np.empty(n_links)
    v0, v1, v1_r, turn = np.empty(n_s), np.empty(n_s), np.empty(n_s), np.empty(n_s)
    link_v0, link_m0 = np.zeros(n_links), np.zeros(n_links)
    link_v1, link_v1r, link_grow = np.zeros(n_links), np.zeros(n_links), np.zeros(n_links)
    grow_d, mgrow_d = np.empty(n_s), np.empty(n_s)
    centres = np.empty((n_s, 3))
    # how fast each margin can grow away from an end, per unit of a motion's largest joint:
    # from the lowest relief (which may be below 0) to the whole margin over ``near``
    grow = np.empty(margin.shape[0])
    for s in range(margin.shape[0]):
        low = 0.0
        for e in range(relief.shape[0]):
            low = min(low, relief[e, s])
        grow[s] = (margin[s] - low) / near
    q = np.empty(dof)
    dq = np.empty(dof)
    out = np.zeros(qa.shape[0], dtype=np.bool_)
    sp = (speed, mspeed, link_speed, v0, link_v0, link_m0, v1, link_v1, link_v1r, grow_d,
          mgrow_d, link_grow, turn, centres)  # fmt: skip
    spent = 0
    for i in range(qa.shape[0]):
        if spent >= budget:
            used[i] = -1
            continue
        d = 0.0
        for j in range(dof):
            dq[j] = qb[i, j] - qa[i, j]
            d = max(d, abs(dq[j]))
        link_speed[:] = 0.0
        for li in range(n_links):  # a link's mesh points (and so its spheres' triangles)
            v = 0.0
            for j in range(dof):
                v += link_reach[li, j] * abs(dq[j])
            mesh_speed[li] = v
        motion_growth_nb(dq, kin, chain, below, below_r, v1, v1_r, turn)
        link_v1[:] = 0.0
        link_v1r[:] = 0.0
        link_grow[:] = 0.0
        for s in range(n_s):
            li = s_link[s]
            grow_d[s] = grow[s] * d  # the margin grows away from an end at most this fast
            mgrow_d[s] = grow[n_s + s] * d  # and the mesh layer's
            v = grow_d[s]
            for j in range(dof):
                v += reach[s, j] * abs(dq[j])
            speed[s] = v
            link_speed[li] = max(link_speed[li], v)
            # the mesh it holds (at least as fast as its centre), and the mesh layer's margin
            mspeed[s] = max(v - grow_d[s], mesh_speed[li]) + mgrow_d[s]
            link_v1[li] = max(link_v1[li], v1[s])
            link_v1r[li] = max(link_v1r[li], v1_r[s])
            link_grow[li] = max(link_grow[li], grow_d[s])
        n = _count(d, resolution)
        args = (margin, ends, relief, near, margins, kin, s_link, s_local, balls, grid, frames)
        hit = not (_clear_on(qa[i], dq, 0.0, q, args) and _clear_on(qa[i], dq, 1.0, q, args))
        step = 1  # then samples 1, 3, 5... of the coarsest power of two, then finer
        while step * 2 <= n - 2:
            step *= 2
        while not hit and step >= 1:
            kk = step
            while kk < n - 1:
                if not _clear_on(qa[i], dq, kk / (n - 1), q, args):
                    hit = True
                    break
                kk += 2 * step
            step //= 2
        used[i] = 0
        if hit:
            continue
        floor = min_step / d if d > 0.0 else 1.0
        t = 0.0
        while True:
            if spent >= budget:
                used[i] = -1
                break
            spent += 1
            used[i] += 1
            for j in range(dof):
                q[j] = qa[i, j] + t * dq[j]
            _margins(q, margin, ends, relief, near, margins)
            ds = _advance(q, dq, sp, kin, s_link, s_local, balls, chain, margins, grid,
                          frames, 1.0 - t)  # fmt: skip
            if ds >= 1.0 - t:
                out[i] = True
                break
            if ds < floor:  # touching (ds < 0), or a graze closer than min_step certifies
                break
            t += ds
    return out
