"""Points on 3D scenes and on the robot: what a depth camera would give, as MπNets uses.

``scene_points``: points on the obstacles' surfaces, in proportion to their areas.
``robot_points``: points on the Panda's link hulls at a configuration (a fixed, area-weighted
set per link, moved by forward kinematics). ``observe_points``: both, labelled (column 3:
0 = robot, 1 = obstacle), with optional sensor noise and dropout.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np

from cdmp.geometry.shapes3d import quat_to_matrix
from cdmp.types import Cuboid, Cylinder, Obstacle, Sphere

ROBOT, OBSTACLE = 0.0, 1.0


def _area(o: Obstacle) -> float:
    if isinstance(o, Cuboid):
        a, b, c = o.size
        return 2 * (a * b + b * c + a * c)
    if isinstance(o, Cylinder):
        return 2 * np.pi * o.radius * (o.radius + o.height)
    if isinstance(o, Sphere):
        return 4 * np.pi * o.radius**2
    raise ValueError(f"not a 3D obstacle: {o.type}")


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


@functools.cache
def _robot_surface(n: int = 4096, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A fixed set of ``n`` points on the link hulls (link frames): ``(link (n,), xyz (n, 3))``."""
    from cdmp.robots.panda.spheres import hull_surface_points, link_hulls

    rng = np.random.default_rng(seed)
    hulls = link_hulls()
    area = np.array([h.area for h in hulls])
    counts = rng.multinomial(n, area / area.sum())
    link = np.concatenate([np.full(c, i) for i, c in enumerate(counts)])
    xyz = np.concatenate([hull_surface_points(h, c, rng) for h, c in zip(hulls, counts)])
    return link, xyz


def robot_points(q: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points on the Panda's surface at ``q (7,)`` -> ``(n, 3)``."""
    from cdmp.robots.panda.kinematics import fk_numpy

    link, xyz = _robot_surface()
    pick = rng.choice(len(link), n, replace=n > len(link))
    f = fk_numpy(np.asarray(q)[None])[0][link[pick]]
    return np.einsum("nij,nj->ni", f[:, :3, :3], xyz[pick]) + f[:, :3, 3]


def observe_points(
    obstacles: Sequence[Obstacle],
    q_start: np.ndarray,
    rng: np.random.Generator,
    n_scene: int = 4096,
    n_robot: int = 2048,
    noise: float = 0.0,
    dropout: float = 0.0,
) -> np.ndarray:
    """MπNets' observation: labelled points ``(n_scene + n_robot, 4)`` (x, y, z, label).

    ``noise``: std (m) of Gaussian sensor noise; ``dropout``: share of scene points lost (the
    survivors are resampled with replacement so that the size stays fixed)."""
    pts = scene_points(obstacles, n_scene, rng)
    if dropout > 0 and len(pts):
        keep = pts[rng.random(len(pts)) >= dropout]
        pts = keep[rng.integers(0, len(keep), n_scene)] if len(keep) else pts
    if noise > 0:
        pts = pts + rng.normal(0, noise, pts.shape)
    rob = robot_points(q_start, n_robot, rng)
    return np.concatenate(
        [np.c_[rob, np.full(len(rob), ROBOT)], np.c_[pts, np.full(len(pts), OBSTACLE)]]
    )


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


def robot_points_rows(q: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """:func:`robot_points` for many configurations ``q (P, 7)`` -> ``(P, n, 3)``."""
    from cdmp.robots.panda.kinematics import fk_numpy

    link, xyz = _robot_surface()
    if n <= len(link):  # without replacement, as robot_points
        pick = np.argsort(rng.random((len(q), len(link))), axis=1)[:, :n]
    else:
        pick = rng.integers(0, len(link), (len(q), n))
    f = fk_numpy(q)  # (P, L, 4, 4)
    fr = f[np.arange(len(q))[:, None], link[pick]]  # (P, n, 4, 4)
    return np.einsum("pnij,pnj->pni", fr[..., :3, :3], xyz[pick]) + fr[..., :3, 3]


def observe_points_rows(
    arrays: dict[str, np.ndarray],
    q_start: np.ndarray,
    rng: np.random.Generator,
    n_scene: int = 4096,
    n_robot: int = 2048,
) -> np.ndarray:
    """:func:`observe_points` (no noise or dropout) for many rows: packed obstacles as in
    :func:`scene_points_rows`, ``q_start (P, 7)`` -> labelled clouds ``(P, n_robot + n_scene,
    4)``, robot points first."""
    rob = robot_points_rows(np.asarray(q_start, dtype=np.float64), n_robot, rng)
    pts = scene_points_rows(arrays, n_scene, rng)
    p = len(rob)
    return np.concatenate(
        [
            np.concatenate([rob, np.full((p, n_robot, 1), ROBOT)], 2),
            np.concatenate([pts, np.full((p, n_scene, 1), OBSTACLE)], 2),
        ],
        1,
    )
