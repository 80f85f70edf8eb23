"""Collision spheres fitted to any arm's collision geometry (meshes, and primitives as
polyhedra that hold them): each link's surface sampled on a grid and its inside by winding
number, the points split into clusters (k-means, seeded), each cluster held by the smallest
ball about its mean, grown past the surface grid's spacing so that the whole surface is
covered. The Panda's shipped spheres (:mod:`cdmp.robots.panda.spheres`) and any other arm's
(:mod:`cdmp.robots.description`) come from here."""

from __future__ import annotations

import numba as nb
import numpy as np

from cdmp.robots.urdf import ArmDescription


def surface_grid(v: np.ndarray, f: np.ndarray, h: float) -> np.ndarray:
    """Points on every triangle of a mesh (``v (V, 3)``, ``f (F, 3)``) on a barycentric grid
    fine enough that any point of the surface lies within ``h`` of one -> ``(N, 3)``."""
    tri = v[f]
    k_all = np.maximum(1, np.ceil(np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2).max(1) / h))
    out = [v]
    for k in np.unique(k_all).astype(int):
        sel = tri[k_all == k]
        ii, jj = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
        m = ii + jj <= k
        a, b = (ii[m] / k)[None, :, None], (jj[m] / k)[None, :, None]
        e1, e2 = (sel[:, 1] - sel[:, 0])[:, None], (sel[:, 2] - sel[:, 0])[:, None]
        out.append((sel[:, 0, None] + a * e1 + b * e2).reshape(-1, 3))
    return np.concatenate(out)


@nb.njit(cache=True, parallel=False)
def winding_numbers(points, tri):
    """Generalised winding number of each point ``(N, 3)`` w.r.t. triangles ``(F, 3, 3)``:
    about 1 inside a closed mesh, 0 outside (robust to small holes)."""
    out = np.zeros(points.shape[0])
    for i in range(points.shape[0]):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        total = 0.0
        for t in range(tri.shape[0]):
            ax, ay, az = tri[t, 0, 0] - px, tri[t, 0, 1] - py, tri[t, 0, 2] - pz
            bx, by, bz = tri[t, 1, 0] - px, tri[t, 1, 1] - py, tri[t, 1, 2] - pz
            cx, cy, cz = tri[t, 2, 0] - px, tri[t, 2, 1] - py, tri[t, 2, 2] - pz
            la = np.sqrt(ax * ax + ay * ay + az * az)
            lb = np.sqrt(bx * bx + by * by + bz * bz)
            lc = np.sqrt(cx * cx + cy * cy + cz * cz)
            det = ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)
            dot_ab = ax * bx + ay * by + az * bz
            dot_bc = bx * cx + by * cy + bz * cz
            dot_ca = cx * ax + cy * ay + cz * az
            den = la * lb * lc + dot_ab * lc + dot_bc * la + dot_ca * lb
            total += 2.0 * np.arctan2(det, den)
        out[i] = total / (4.0 * np.pi)
    return out


def fit_mesh(
    desc: ArmDescription,
    counts,
    h: float = 0.003,
    seed: int = 0,
    surface: float = 0.002,
    interior: float | None = None,
) -> list[list[list[float]]]:
    """Per link ``[[x, y, z, r], ...]`` (link frame): ``counts[l]`` balls covering link
    ``l``'s collision meshes (primitives as polyhedra that hold them), tighter than covering
    their hulls where a mesh is concave. Each cluster of points (the mesh surface on a
    ``surface`` grid, vertices, and a grid of spacing ``interior`` (default ``h``) inside the
    mesh by winding number) gets the smallest ball about its mean holding it, grown by
    ``h``: every surface point lies within ``surface < h`` of a sample, so the balls cover
    the whole surface."""
    from scipy.cluster.vq import kmeans2

    from cdmp.robots.meshes import geometry_triangles

    if surface >= h:
        raise ValueError(f"the surface grid ({surface}) must be finer than the growth ({h})")
    step = interior or h
    rng = np.random.default_rng(seed)
    out = []
    for geoms, k in zip(desc.geometry, counts):
        if not geoms or k < 1:
            out.append([])
            continue
        pts = []
        for g in geoms:
            v, f = geometry_triangles(g)
            v = v @ g.origin[:3, :3].T + g.origin[:3, 3]
            lo, hi = v.min(0), v.max(0)
            grid = np.stack(
                np.meshgrid(*[np.arange(a, b + step, step) for a, b in zip(lo, hi)]), -1
            )
            grid = grid.reshape(-1, 3)
            inside = winding_numbers(grid, np.ascontiguousarray(v[f])) > 0.5
            pts += [surface_grid(v, f, surface), grid[inside]]
        pts = np.concatenate(pts)
        _, lab = kmeans2(pts, k, seed=int(rng.integers(2**31)), minit="++")
        balls = []
        for c in range(k):
            p = pts[lab == c]
            if len(p):
                m = p.mean(0)
                balls.append([*m.tolist(), float(np.linalg.norm(p - m, axis=1).max() + h)])
        out.append(balls)
    return out
