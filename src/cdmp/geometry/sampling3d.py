"""Points on 3D scenes: what a depth camera would give of the obstacles, as MπNets uses.

``scene_points``: points on the obstacles' surfaces, in proportion to their areas;
``scene_points_rows``: the same for many packed dataset rows at once; ``surface_grid``: an
even grid on every surface, its edges and corners, no point of which is farther than
``spacing / sqrt(2)`` from a grid point (a closer look than random points, whose gaps have no
bound), and ``GridCover``: what that grid promises a sphere check. (The robot's own points
are the robot's business: ``cdmp.robots.panda.surface``.)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numba as nb
import numpy as np

from cdmp.geometry.shapes3d import quat_to_matrix
from cdmp.types import Cuboid, Cylinder, Obstacle, Sphere


def _area(o: Obstacle) -> float:
    if isinstance(o, Cuboid):
        a, b, c = o.size
        return 2 * (a * b + b * c + a * c)
    if isinstance(o, Cylinder):
        return 2 * np.pi * o.radius * (o.radius + o.height)
    if isinstance(o, Sphere):
        return 4 * np.pi * o.radius**2
    raise ValueError(f"not a 3D obstacle: {o.type}")


def _grid(a: float, b: float, spacing: float) -> np.ndarray:
    """Cell centres ``(n, 2)`` of the coarsest grid over ``[-a/2, a/2] x [-b/2, b/2]`` whose
    cells are no wider than ``spacing`` on either side."""
    na, nb = _cells(a, spacing), _cells(b, spacing)
    u = (np.arange(na) + 0.5) / na * a - a / 2
    v = (np.arange(nb) + 0.5) / nb * b - b / 2
    return np.stack(np.meshgrid(u, v, indexing="ij"), -1).reshape(-1, 2)


# what a grid point of :func:`surface_grid_patches` stands for (``SurfacePatches.kind``)
PLAIN = 0  # the surface within rho of it (a curved surface's point)
CELL = 1  # its flat face's cell: the rectangle of half-edges ``axes`` around it
WEDGE = 2  # a rim's point: the surface within rho of it, in the wedge of its faces
COVERED = 3  # a box's edge or corner: its faces' cells cover it


@dataclass(frozen=True)
class SurfacePatches:
    """What each point of an even surface grid stands for (:func:`surface_grid_patches`),
    for a check that uses more than the points (the Panda's mesh layer).

    ``normal (M, 3)``: an outward unit normal of a plane through the point that supports its
    (convex) obstacle (on an edge or a rim, the mean of its faces'); ``kind (M,)``: one of
    :data:`PLAIN`, :data:`CELL`, :data:`WEDGE`, :data:`COVERED`; ``axes (M, 2, 3)``: a
    cell's unit edge directions (in its face), a wedge's two faces' unit normals (orthogonal),
    else zeros; ``half (M, 2)``: a cell's half-edges along them (m). A face's cells tile it,
    so every surface point lies in a cell or within ``rho`` of a plain or wedge point."""

    normal: np.ndarray
    kind: np.ndarray
    axes: np.ndarray
    half: np.ndarray

    def __len__(self) -> int:
        return len(self.kind)

    @staticmethod
    def of(normal, kind: int, axes=None, half=None) -> SurfacePatches:
        """Points of one ``kind`` with their ``normal (n, 3)`` (``axes``, ``half``: zeros
        where not given)."""
        n = len(normal)
        axes = np.zeros((n, 2, 3)) if axes is None else np.asarray(axes, np.float64)
        half = np.zeros((n, 2)) if half is None else np.asarray(half, np.float64)
        return SurfacePatches(np.asarray(normal, np.float64), np.full(n, kind, np.int64), axes,
                              half)  # fmt: skip

    def take(self, idx) -> SurfacePatches:
        """The patches of the points ``idx`` (indices or a mask)."""
        idx = np.asarray(idx)
        if idx.dtype == np.bool_:
            idx = np.flatnonzero(idx)
        # np.take along the first axis: several times faster than fancy indexing here
        arrays = (self.normal, self.kind, self.axes, self.half)
        return SurfacePatches(*(np.take(a, idx, axis=0) for a in arrays))

    @staticmethod
    def concat(parts: Sequence[SurfacePatches]) -> SurfacePatches:
        if not parts:
            return SurfacePatches(np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros((0, 2, 3)),
                                  np.zeros((0, 2)))  # fmt: skip
        return SurfacePatches(*(np.concatenate([getattr(p, k) for p in parts])
                                for k in ("normal", "kind", "axes", "half")))  # fmt: skip


def _surface_grid(o: Obstacle, spacing: float) -> tuple[np.ndarray, SurfacePatches]:
    """One primitive's surface grid (world frame) -> ``(points (n, 3), patches)``: every
    point of the surface within ``spacing / sqrt(2)`` of one (measured along the surface, so
    also in space), and the edges (a box's, a cylinder's rims) sampled no more than
    ``spacing`` apart, corners included (:class:`GridCover`). What each point stands for:
    :class:`SurfacePatches` (its normal supports the primitive: the primitive is convex, so
    it lies wholly on the plane's inner side)."""
    if isinstance(o, Sphere):  # a latitude-longitude grid, rows spaced along the meridian
        rows = max(1, int(np.ceil(np.pi * o.radius / spacing)))
        pts = []
        for i in range(rows):
            th = (i + 0.5) / rows * np.pi
            ring = max(1, int(np.ceil(2 * np.pi * o.radius * np.sin(th) / spacing)))
            ph = (np.arange(ring) + 0.5) / ring * 2 * np.pi
            pts.append(np.c_[np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph),
                             np.full(ring, np.cos(th))])  # fmt: skip
        unit = np.concatenate(pts)
        return np.asarray(o.center) + o.radius * unit, SurfacePatches.of(unit, PLAIN)
    r = quat_to_matrix(o.quaternion)
    if isinstance(o, Cuboid):  # most of a scene: one kernel (the reference below, tested)
        pts, normal, kind, axes, half = _cuboid_grid_nb(
            np.asarray(o.size, dtype=np.float64), float(spacing), r,
            np.asarray(o.center, dtype=np.float64),
        )  # fmt: skip
        return pts, SurfacePatches(normal, kind, axes, half)
    return _surface_grid_np(o, spacing, r)


def _surface_grid_np(
    o: Obstacle, spacing: float, r: np.ndarray
) -> tuple[np.ndarray, SurfacePatches]:
    """:func:`_surface_grid` of a cuboid or a cylinder in numpy (rotation ``r (3, 3)``): for
    a cuboid, the reference of :func:`_cuboid_grid_nb`."""
    loc, parts = [], []
    if isinstance(o, Cuboid):
        size = np.asarray(o.size, dtype=np.float64)
        for axis, (u, v) in enumerate(((1, 2), (0, 2), (0, 1))):
            uv = _grid(size[u], size[v], spacing)
            m = len(uv)
            half = np.array([size[u] / (2 * _cells(size[u], spacing)),
                             size[v] / (2 * _cells(size[v], spacing))])  # fmt: skip
            edge = np.zeros((2, 3))
            edge[0, u], edge[1, v] = 1.0, 1.0
            f = np.zeros((2 * m, 3))  # the face at +size/2, then at -size/2
            f[:, u], f[:, v] = np.tile(uv[:, 0], 2), np.tile(uv[:, 1], 2)
            f[:m, axis], f[m:, axis] = size[axis] / 2, -size[axis] / 2
            n = np.zeros((2 * m, 3))
            n[:m, axis], n[m:, axis] = 1.0, -1.0
            loc.append(f)
            parts.append(SurfacePatches(n, np.full(2 * m, CELL, np.int64),
                                        np.broadcast_to(edge, (2 * m, 2, 3)),
                                        np.broadcast_to(half, (2 * m, 2))))  # fmt: skip
        h = size / 2
        for axis in range(3):  # the 12 edges, each from corner to corner, 4 at a time
            u, v = [k for k in range(3) if k != axis]
            t = np.linspace(-1.0, 1.0, _cells(size[axis], spacing) + 1)
            for su in (1.0, -1.0):
                for sv in (1.0, -1.0):
                    e = np.zeros((len(t), 3))
                    e[:, axis], e[:, u], e[:, v] = t * h[axis], su * h[u], sv * h[v]
                    loc.append(e)
                    n = np.zeros(3)
                    n[u], n[v] = su / np.sqrt(2.0), sv / np.sqrt(2.0)
                    parts.append(SurfacePatches.of(np.broadcast_to(n, (len(t), 3)), COVERED))
    else:  # cylinder: the side unrolled, and each cap's square cells, those past the rim on it
        rad, h = o.radius, o.height
        side = _grid(2 * np.pi * rad, h, spacing)
        th = side[:, 0] / rad
        loc.append(np.c_[rad * np.cos(th), rad * np.sin(th), side[:, 1]])
        parts.append(SurfacePatches.of(np.c_[np.cos(th), np.sin(th), np.zeros(len(th))], PLAIN))
        cap = _grid(2 * rad, 2 * rad, spacing)
        half = 2 * rad / (2 * _cells(2 * rad, spacing))
        cap = cap[np.linalg.norm(cap, axis=1) < rad + spacing]
        corner = np.linalg.norm(np.abs(cap) + half, axis=1)
        inside = corner <= rad  # a cell wholly on the cap: itself; else its centre on the disc
        cap = cap * np.minimum(1.0, rad / np.maximum(np.linalg.norm(cap, axis=1), 1e-12))[:, None]
        n_rim = max(3, int(np.ceil(2 * np.pi * rad / spacing)))
        ph = np.arange(n_rim) / n_rim * 2 * np.pi
        edge = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        for z in (h / 2, -h / 2):
            up = np.array([0.0, 0.0, np.sign(z)])
            loc.append(np.c_[cap, np.full(len(cap), z)])
            k = np.where(inside, CELL, PLAIN).astype(np.int64)
            axes = np.tile(edge, (len(cap), 1, 1)) * inside[:, None, None]
            halves = np.full((len(cap), 2), half) * inside[:, None]
            parts.append(SurfacePatches(np.tile(up, (len(cap), 1)), k, axes, halves))
            loc.append(np.c_[rad * np.cos(ph), rad * np.sin(ph), np.full(n_rim, z)])  # the rim
            side_n = np.c_[np.cos(ph), np.sin(ph), np.zeros(n_rim)]
            faces = np.stack([side_n, np.tile(up, (n_rim, 1))], axis=1)
            parts.append(SurfacePatches.of((side_n + up) / np.sqrt(2.0), WEDGE, faces))
    pt = SurfacePatches.concat(parts)
    # (M, 2, 3) rotated as (2M, 3) rows: one matrix product, not M small ones (7x faster)
    axes = (pt.axes.reshape(-1, 3) @ r.T).reshape(pt.axes.shape)
    out = SurfacePatches(pt.normal @ r.T, pt.kind, axes, pt.half)
    return np.concatenate(loc) @ r.T + np.asarray(o.center), out


def _cells(a: float, spacing: float) -> int:
    """How many cells :func:`_grid` puts along a side of length ``a``."""
    return max(1, int(np.ceil(a / spacing)))


@nb.njit(cache=True)
def _cuboid_count_nb(size, spacing) -> int:
    """How many points :func:`_cuboid_grid_nb` makes for a cuboid of ``size (3,)``."""
    c0 = max(1, int(np.ceil(size[0] / spacing)))
    c1 = max(1, int(np.ceil(size[1] / spacing)))
    c2 = max(1, int(np.ceil(size[2] / spacing)))
    return 2 * (c1 * c2 + c0 * c2 + c0 * c1) + 4 * (c0 + c1 + c2 + 3)


@nb.njit(cache=True)
def _cuboid_fill_nb(size, spacing, r, center, i, pts, normal, kind, axes, half):
    """A cuboid's surface grid written into the arrays from row ``i`` on (see
    :func:`_cuboid_grid_nb`; ``axes`` and ``half`` only where a cell sets them: the caller
    zeroes them)."""
    cells = np.empty(3, dtype=np.int64)
    for k in range(3):
        cells[k] = max(1, int(np.ceil(size[k] / spacing)))
    faces = ((1, 2), (0, 2), (0, 1))
    loc = np.zeros(3)
    nrm = np.zeros(3)
    for axis in range(3):
        u, v = faces[axis]
        na, nb_ = cells[u], cells[v]
        hu, hv = size[u] / (2 * na), size[v] / (2 * nb_)
        for side in (1.0, -1.0):
            for a in range(na):
                x = (a + 0.5) / na * size[u] - size[u] / 2
                for b in range(nb_):
                    loc[u] = x
                    loc[v] = (b + 0.5) / nb_ * size[v] - size[v] / 2
                    loc[axis] = side * size[axis] / 2
                    nrm[:] = 0.0
                    nrm[axis] = side
                    for j in range(3):
                        pts[i, j] = (loc[0] * r[j, 0] + loc[1] * r[j, 1] + loc[2] * r[j, 2]
                                     + center[j])  # fmt: skip
                        normal[i, j] = nrm[0] * r[j, 0] + nrm[1] * r[j, 1] + nrm[2] * r[j, 2]
                        # the cell's edges: unit vectors along u and v, rotated
                        axes[i, 0, j] = r[j, u]
                        axes[i, 1, j] = r[j, v]
                    kind[i] = CELL
                    half[i, 0], half[i, 1] = hu, hv
                    i += 1
    for axis in range(3):
        u = 1 if axis == 0 else 0
        v = 1 if axis == 2 else 2
        t = np.linspace(-1.0, 1.0, cells[axis] + 1)
        for su in (1.0, -1.0):
            for sv in (1.0, -1.0):
                for k in range(t.shape[0]):
                    loc[axis] = t[k] * (size[axis] / 2)
                    loc[u], loc[v] = su * (size[u] / 2), sv * (size[v] / 2)
                    nrm[:] = 0.0
                    nrm[u], nrm[v] = su / np.sqrt(2.0), sv / np.sqrt(2.0)
                    for j in range(3):
                        pts[i, j] = (loc[0] * r[j, 0] + loc[1] * r[j, 1] + loc[2] * r[j, 2]
                                     + center[j])  # fmt: skip
                        normal[i, j] = nrm[0] * r[j, 0] + nrm[1] * r[j, 1] + nrm[2] * r[j, 2]
                    kind[i] = COVERED
                    i += 1
    return i


@nb.njit(cache=True)
def _cuboid_grid_nb(size, spacing, r, center):
    """A cuboid's surface grid as :func:`_surface_grid_np` makes it, in one pass (the same
    points in the same order): each face's cells (the face at +size/2, then at -size/2,
    for the axes x, y, z), then the 12 edges corner to corner (for each axis, the four
    signs of the other two), rotated by ``r (3, 3)`` and placed at ``center (3,)`` ->
    ``(points (M, 3), normal (M, 3), kind (M,), axes (M, 2, 3), half (M, 2))``."""
    m = _cuboid_count_nb(size, spacing)
    pts, normal = np.empty((m, 3)), np.empty((m, 3))
    kind = np.empty(m, dtype=np.int64)
    axes, half = np.zeros((m, 2, 3)), np.zeros((m, 2))
    _cuboid_fill_nb(size, spacing, r, center, 0, pts, normal, kind, axes, half)
    return pts, normal, kind, axes, half


@nb.njit(cache=True)
def _cuboids_fill_nb(sizes, spacing, rots, centres, starts, pts, normal, kind, axes, half):
    """:func:`_cuboid_fill_nb` of cuboid ``k`` (``sizes (K, 3)``, ``rots (K, 3, 3)``,
    ``centres (K, 3)``) from row ``starts[k]`` on, for every ``k``."""
    for k in range(sizes.shape[0]):
        _cuboid_fill_nb(sizes[k], spacing, rots[k], centres[k], starts[k], pts, normal, kind,
                        axes, half)  # fmt: skip


def surface_grid(obstacles: Sequence[Obstacle], spacing: float) -> np.ndarray:
    """An even grid on every obstacle's surface, edges and corners -> ``(M, 3)``: each point
    of every surface lies within ``spacing / sqrt(2)`` of a grid point; what that promises a
    sphere check: :class:`GridCover`."""
    return surface_grid_patches(obstacles, spacing)[0]


def surface_grid_normals(
    obstacles: Sequence[Obstacle], spacing: float
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`surface_grid` with each point's outward normal -> ``(points (M, 3), normals
    (M, 3))``: the normal of a plane through the point that supports its obstacle (a depth
    camera's surface normal; on an edge or a rim, one within its faces' normal cone)."""
    pts, patches = surface_grid_patches(obstacles, spacing)
    return pts, patches.normal


def surface_grid_patches(
    obstacles: Sequence[Obstacle], spacing: float
) -> tuple[np.ndarray, SurfacePatches]:
    """:func:`surface_grid` with what each point stands for -> ``(points (M, 3), patches)``
    (:class:`SurfacePatches`: its supporting normal, and its face's cell where it has one)."""
    if not len(obstacles):
        return np.zeros((0, 3)), SurfacePatches.concat([])
    # the cuboids (most of a scene) written by one kernel straight into the whole scene's
    # arrays, the other shapes copied in: the points of :func:`_surface_grid` in order
    spacing = float(spacing)
    boxes = [k for k, o in enumerate(obstacles) if isinstance(o, Cuboid)]
    others = {k: _surface_grid(o, spacing) for k, o in enumerate(obstacles)
              if not isinstance(o, Cuboid)}  # fmt: skip
    sizes = np.array([obstacles[k].size for k in boxes], dtype=np.float64).reshape(-1, 3)
    counts = np.zeros(len(obstacles), dtype=np.int64)
    counts[boxes] = [_cuboid_count_nb(z, spacing) for z in sizes]
    for k, (p, _) in others.items():
        counts[k] = len(p)
    starts = np.concatenate([[0], np.cumsum(counts)])
    m = int(starts[-1])
    pts, normal = np.empty((m, 3)), np.empty((m, 3))
    kind = np.empty(m, dtype=np.int64)
    axes, half = np.zeros((m, 2, 3)), np.zeros((m, 2))
    if boxes:
        rots = np.array([quat_to_matrix(obstacles[k].quaternion) for k in boxes])
        centres = np.array([obstacles[k].center for k in boxes], dtype=np.float64)
        _cuboids_fill_nb(sizes, spacing, rots.reshape(-1, 3, 3), centres.reshape(-1, 3),
                         starts[boxes], pts, normal, kind, axes, half)  # fmt: skip
    for k, (p, q) in others.items():
        sl = slice(starts[k], starts[k + 1])
        pts[sl], normal[sl], kind[sl], axes[sl], half[sl] = p, q.normal, q.kind, q.axes, q.half
    return pts, SurfacePatches(normal, kind, axes, half)


@dataclass(frozen=True)
class GridCover:
    """What :func:`surface_grid` of spacing ``s`` promises: a ball of radius ``r`` that
    touches an obstacle has a grid point within ``r + margin(r)`` of its centre.

    Why, for a convex primitive (each obstacle is one): let ``p`` be the obstacle's point
    nearest the centre ``c`` (outside), or the surface point nearest it (inside, at depth
    ``<= r``: else the ball touches no surface, and no surface point can tell), ``h = |c - p|
    <= r``, and ``g`` the grid point of ``p``'s face cell, edge or rim nearest ``p``. Then
    ``|c - g|^2 = h^2 + |p - g|^2 + 2 (c - p).(p - g)``, with ``|p - g| <= rho = s / sqrt(2)``.
    On a flat face ``c - p`` is normal to it and ``p - g`` lies in it (the term is 0); on a
    box's edge ``c - p`` is normal to the edge and ``p - g`` along it, and at a corner
    ``g = p``; on a cylinder's side or rim ``p - g`` leaves the tangent plane by at most the
    sagitta ``sag = s^2 / (8 R)`` of an arc of ``s / 2`` on radius ``R`` (inside, the term is
    negative). So ``|c - g|^2 <= r^2 + rho^2 + 2 r sag``: ``margin(r) = sqrt(r^2 + rho^2 + 2 r
    sag) - r`` (2 mm for a 5 cm sphere at ``s`` = 2 cm among boxes), far less than ``rho``.
    A sphere obstacle's latitude-longitude grid is held to the plain bound ``rho`` (``|c - g|
    <= h + |p - g|``)."""

    rho: float  # m, no surface point farther from a grid point
    sag: float  # m, the curved surfaces' sagitta (0 among boxes)
    plain: bool  # the margin is rho (a sphere obstacle's grid, or points that promise nothing)

    @staticmethod
    def of(obstacles: Sequence[Obstacle], spacing: float) -> GridCover:
        radii = [o.radius for o in obstacles if isinstance(o, Cylinder)]
        sag = spacing**2 / (8 * min(radii)) if radii else 0.0
        plain = any(isinstance(o, Sphere) for o in obstacles)
        return GridCover(spacing / np.sqrt(2.0), float(sag), plain)

    @staticmethod
    def from_points(points: np.ndarray, quantile: float = 0.95) -> GridCover:
        """For points that promise nothing (a sensor's cloud): the plain bound with ``rho``
        estimated as the ``quantile`` of each point's distance to its nearest neighbour (a
        grid's spacing, at least its cover radius; about the gaps of an even cloud). An
        estimate: a hole in the cloud wider than that is not seen."""
        from scipy.spatial import cKDTree

        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(pts) < 2:
            return GridCover(0.0, 0.0, True)
        d, _ = cKDTree(pts).query(pts, k=2)
        return GridCover(float(np.quantile(d[:, 1], quantile)), 0.0, True)

    def margins(self, radii: np.ndarray, extra: float = 0.0) -> np.ndarray:
        """What each ball of ``radii (S,)`` must keep from the grid points to keep ``extra``
        (m) from the obstacles -> ``(S,)``: the class's ``margin(r)`` of the ball grown by
        ``extra``, plus ``extra``."""
        r = np.asarray(radii, dtype=np.float64) + extra
        if self.plain:
            return np.full(r.shape, extra + self.rho)
        return extra + np.sqrt(r * r + self.rho**2 + 2 * r * self.sag) - r


def _on_surface(o: Obstacle, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` uniform points on one primitive's surface (world frame) -> ``(n, 3)``."""
    if isinstance(o, Sphere):
        v = rng.standard_normal((n, 3))
        return np.asarray(o.center) + o.radius * v / np.linalg.norm(v, axis=1, keepdims=True)
    r = quat_to_matrix(o.quaternion)
    if isinstance(o, Cuboid):
        h = np.asarray(o.size) / 2
        faces = np.array(
            [h[1] * h[2], h[1] * h[2], h[0] * h[2], h[0] * h[2], h[0] * h[1], h[0] * h[1]]
        )
        f = rng.choice(6, n, p=faces / faces.sum())
        loc = rng.uniform(-1, 1, (n, 3)) * h
        axis, sign = f // 2, np.where(f % 2 == 0, 1.0, -1.0)
        loc[np.arange(n), axis] = sign * h[axis]
    else:  # cylinder: side or caps by area
        side = 2 * np.pi * o.radius * o.height
        cap = np.pi * o.radius**2
        k = rng.choice(3, n, p=np.array([side, cap, cap]) / (side + 2 * cap))
        th = rng.uniform(0, 2 * np.pi, n)
        rad = np.where(k == 0, o.radius, o.radius * np.sqrt(rng.random(n)))
        z = np.where(
            k == 0, rng.uniform(-0.5, 0.5, n) * o.height, np.where(k == 1, 0.5, -0.5) * o.height
        )
        loc = np.c_[rad * np.cos(th), rad * np.sin(th), z]
    return loc @ r.T + np.asarray(o.center)


def scene_points(obstacles: Sequence[Obstacle], n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points on the union of the obstacles' surfaces, by area -> ``(n, 3)``."""
    if not len(obstacles):
        return np.zeros((0, 3))
    area = np.array([_area(o) for o in obstacles])
    counts = rng.multinomial(n, area / area.sum())
    return np.concatenate([_on_surface(o, c, rng) for o, c in zip(obstacles, counts) if c])


def _quats_to_matrices(q: np.ndarray) -> np.ndarray:
    """``[w, x, y, z]`` rows ``(..., 4)`` -> rotation matrices ``(..., 3, 3)``."""
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def _pick(weights: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Categorical draws: ``weights (..., K)`` (unnormalised), uniforms ``u (..., n)`` ->
    indices ``(..., n)`` (row-wise inverse CDF)."""
    k = weights.shape[-1]
    w = weights.reshape(-1, k)
    cdf = np.cumsum(w, axis=1)
    cdf = cdf / np.maximum(cdf[:, -1:], 1e-300)
    # one sorted search for all rows: row i's CDF and uniforms shifted by 2 i
    off = 2.0 * np.arange(len(w))[:, None]
    uu = u.reshape(len(w), -1)
    idx = np.searchsorted((cdf + off).ravel(), (uu + off).ravel(), side="left")
    idx = idx.reshape(uu.shape) - k * np.arange(len(w))[:, None]
    return np.clip(idx, 0, k - 1).reshape(u.shape)


def scene_points_rows(arrays: dict[str, np.ndarray], n: int, rng: np.random.Generator):
    """:func:`scene_points` for many dataset rows at once (the same distribution).

    ``arrays``: ``cuboids (P, M, 10)`` centre, size, ``[w, x, y, z]``; ``cylinders (P, M, 9)``
    centre, radius, height, quaternion; ``spheres (P, M, 4)``; counts ``n_* (P,)`` ->
    ``(P, n, 3)`` (zeros for a row without obstacles)."""
    cub, cyl, sph = arrays["cuboids"], arrays["cylinders"], arrays["spheres"]
    p = len(cub)
    live = [
        np.arange(a.shape[1])[None] < np.asarray(arrays[k])[:, None]
        for a, k in ((cub, "n_cuboids"), (cyl, "n_cylinders"), (sph, "n_spheres"))
    ]
    a, b, c = cub[..., 3], cub[..., 4], cub[..., 5]
    r, h = cyl[..., 3], cyl[..., 4]
    area = np.concatenate(
        [
            np.where(live[0], 2 * (a * b + b * c + a * c), 0.0),
            np.where(live[1], 2 * np.pi * r * (r + h), 0.0),
            np.where(live[2], 4 * np.pi * sph[..., 3] ** 2, 0.0),
        ],
        axis=1,
    )  # (P, M1 + M2 + M3)
    which = _pick(area, rng.random((p, n)))  # (P, n) primitive of each point
    m1, m2 = cub.shape[1], cyl.shape[1]
    rows = np.repeat(np.arange(p), n).reshape(p, n)
    out = np.zeros((p, n, 3))
    u = rng.random((p, n, 4))
    # cuboids: a face by area, a uniform point on it
    sel = which < m1
    if sel.any():
        g, us = cub[rows[sel], which[sel]], u[sel]  # (k, 10), (k, 4)
        half = g[:, 3:6] / 2
        fa = np.stack(
            [half[:, 1] * half[:, 2], half[:, 0] * half[:, 2], half[:, 0] * half[:, 1]], 1
        )
        face = _pick(np.repeat(fa, 2, axis=1), us[:, :1])[:, 0]  # 0..5
        loc = (2 * us[:, 1:4] - 1) * half
        ax = face // 2
        loc[np.arange(len(loc)), ax] = (
            np.where(face % 2 == 0, 1.0, -1.0) * half[np.arange(len(loc)), ax]
        )
        out[sel] = np.einsum("kij,kj->ki", _quats_to_matrices(g[:, 6:10]), loc) + g[:, :3]
    # cylinders: the side or a cap by area
    sel = (which >= m1) & (which < m1 + m2)
    if sel.any():
        g, us = cyl[rows[sel], which[sel] - m1], u[sel]  # (k, 9), (k, 4)
        rad, hh = g[:, 3], g[:, 4]
        side, cap = 2 * np.pi * rad * hh, np.pi * rad**2
        part = _pick(np.stack([side, cap, cap], 1), us[:, :1])[:, 0]
        th = 2 * np.pi * us[:, 1]
        rr = np.where(part == 0, rad, rad * np.sqrt(us[:, 2]))
        z = np.where(part == 0, us[:, 3] - 0.5, np.where(part == 1, 0.5, -0.5)) * hh
        loc = np.stack([rr * np.cos(th), rr * np.sin(th), z], 1)
        out[sel] = np.einsum("kij,kj->ki", _quats_to_matrices(g[:, 5:9]), loc) + g[:, :3]
    sel = which >= m1 + m2
    if sel.any():
        g = sph[rows[sel], which[sel] - m1 - m2]
        v = rng.standard_normal((len(g), 3))
        out[sel] = g[:, :3] + g[:, 3:4] * v / np.linalg.norm(v, axis=1, keepdims=True)
    out[area.sum(1) <= 0] = 0.0
    return out
