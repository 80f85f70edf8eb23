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
