"""3D scenes as packed arrays and their signed distances: numpy reference, numba fast path,
torch (differentiable). Negative inside.

Packed scene: ``cuboids (B, 15)``: centre (3), rotation matrix rows (9, world <- local),
half sizes (3); ``cylinders (C, 14)``: centre (3), rotation (9), radius, half height (axis =
local z); ``spheres (S, 4)``: centre, radius.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba as nb
import numpy as np

from cdmp.types import Cuboid, Cylinder, Obstacle, Sphere

if TYPE_CHECKING:  # torch loads only when a torch function runs (``import cdmp`` stays light)
    import torch


def quat_to_matrix(q) -> np.ndarray:
    """``[w, x, y, z]`` (any length > 0) -> rotation matrix ``(3, 3)``."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(m: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix ``(3, 3)`` -> ``[w, x, y, z]`` (w >= 0)."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(m).as_quat()
    s = 1.0 if w >= 0 else -1.0
    return (s * w, s * x, s * y, s * z)


@dataclass(frozen=True)
class Scene3D:
    cuboids: np.ndarray  # (B, 15)
    cylinders: np.ndarray  # (C, 14)
    spheres: np.ndarray  # (S, 4)

    @functools.cached_property
    def balls(self) -> np.ndarray:
        """Every obstacle's bounding ball ``(B + C + S, 4)`` (pack order), once per scene."""
        return bounding_spheres(self.cuboids, self.cylinders, self.spheres)

    @staticmethod
    def from_obstacles(obstacles: Sequence[Obstacle]) -> Scene3D:
        cub, cyl, sph = [], [], []
        for o in obstacles:
            if isinstance(o, Cuboid):
                r = quat_to_matrix(o.quaternion)
                cub.append([*o.center, *r.ravel(), *(np.asarray(o.size) / 2)])
            elif isinstance(o, Cylinder):
                r = quat_to_matrix(o.quaternion)
                cyl.append([*o.center, *r.ravel(), o.radius, o.height / 2])
            elif isinstance(o, Sphere):
                sph.append([*o.center, o.radius])
            else:
                raise ValueError(f"not a 3D obstacle: {o.type}")
        return Scene3D(
            np.asarray(cub, dtype=np.float64).reshape(-1, 15),
            np.asarray(cyl, dtype=np.float64).reshape(-1, 14),
            np.asarray(sph, dtype=np.float64).reshape(-1, 4),
        )

    @property
    def n_obstacles(self) -> int:
        return len(self.cuboids) + len(self.cylinders) + len(self.spheres)


# --------------------------------------------------------------------------------------------
# numpy reference
# --------------------------------------------------------------------------------------------


def sdf_np(scene: Scene3D, p: np.ndarray) -> np.ndarray:
    """Signed distance of points ``p (N, 3)`` to the scene -> ``(N,)`` (``inf`` if empty)."""
    p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    d = np.full(len(p), np.inf)
    for b in scene.cuboids:
        loc = (p - b[:3]) @ b[3:12].reshape(3, 3)
        q = np.abs(loc) - b[12:15]
        out = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
        d = np.minimum(d, out)
    for c in scene.cylinders:
        loc = (p - c[:3]) @ c[3:12].reshape(3, 3)
        rad = np.hypot(loc[:, 0], loc[:, 1]) - c[12]
        ax = np.abs(loc[:, 2]) - c[13]
        out = np.hypot(np.maximum(rad, 0), np.maximum(ax, 0)) + np.minimum(np.maximum(rad, ax), 0)
        d = np.minimum(d, out)
    for s in scene.spheres:
        d = np.minimum(d, np.linalg.norm(p - s[:3], axis=1) - s[3])
    return d


# --------------------------------------------------------------------------------------------
# numba: one point against one obstacle; every obstacle's bounding ball (for culling)
# --------------------------------------------------------------------------------------------


@nb.njit(cache=True)
def _cuboid_sdf(b, px, py, pz):
    dx, dy, dz = px - b[0], py - b[1], pz - b[2]
    lx = abs(dx * b[3] + dy * b[6] + dz * b[9]) - b[12]
    ly = abs(dx * b[4] + dy * b[7] + dz * b[10]) - b[13]
    lz = abs(dx * b[5] + dy * b[8] + dz * b[11]) - b[14]
    ox, oy, oz = max(lx, 0.0), max(ly, 0.0), max(lz, 0.0)
    return np.sqrt(ox * ox + oy * oy + oz * oz) + min(max(lx, max(ly, lz)), 0.0)


@nb.njit(cache=True)
def _cylinder_sdf(c, px, py, pz):
    dx, dy, dz = px - c[0], py - c[1], pz - c[2]
    lx = dx * c[3] + dy * c[6] + dz * c[9]
    ly = dx * c[4] + dy * c[7] + dz * c[10]
    lz = dx * c[5] + dy * c[8] + dz * c[11]
    rad = np.sqrt(lx * lx + ly * ly) - c[12]
    ax = abs(lz) - c[13]
    orr, oa = max(rad, 0.0), max(ax, 0.0)
    return np.sqrt(orr * orr + oa * oa) + min(max(rad, ax), 0.0)


@nb.njit(cache=True)
def bounding_spheres(cub, cyl, sph):
    """Every obstacle's bounding ball ``(B + C + S, 4)``: centre, radius (in pack order)."""
    n = cub.shape[0] + cyl.shape[0] + sph.shape[0]
    out = np.empty((n, 4))
    k = 0
    for i in range(cub.shape[0]):
        b = cub[i]
        out[k, :3] = b[:3]
        out[k, 3] = np.sqrt(b[12] ** 2 + b[13] ** 2 + b[14] ** 2)
        k += 1
    for i in range(cyl.shape[0]):
        c = cyl[i]
        out[k, :3] = c[:3]
        out[k, 3] = np.sqrt(c[12] ** 2 + c[13] ** 2)
        k += 1
    for i in range(sph.shape[0]):
        out[k] = sph[i]
        k += 1
    return out


@nb.njit(cache=True)
def obstacle_sdf(k, cub, cyl, sph, px, py, pz):
    """Signed distance of one point to obstacle ``k`` (pack order: cuboids, cylinders, spheres)."""
    nb_, nc = cub.shape[0], cyl.shape[0]
    if k < nb_:
        return _cuboid_sdf(cub[k], px, py, pz)
    if k < nb_ + nc:
        return _cylinder_sdf(cyl[k - nb_], px, py, pz)
    s = sph[k - nb_ - nc]
    dx, dy, dz = px - s[0], py - s[1], pz - s[2]
    return np.sqrt(dx * dx + dy * dy + dz * dz) - s[3]


# --------------------------------------------------------------------------------------------
# torch (differentiable)
# --------------------------------------------------------------------------------------------


def sdf_torch(scene: Scene3D, p: torch.Tensor) -> torch.Tensor:
    """Signed distance of ``p (..., 3)`` -> ``(...,)``; differentiable in ``p`` (``inf`` for
    an empty scene). One scene is one row of :func:`sdf_torch_rows`."""
    import torch

    if not scene.n_obstacles:
        return torch.full(p.shape[:-1], float("inf"), dtype=p.dtype, device=p.device)
    packed = {}
    for key, arr in (
        ("cuboid", scene.cuboids),
        ("cylinder", scene.cylinders),
        ("sphere", scene.spheres),
    ):
        packed[f"{key}s"] = torch.as_tensor(arr, dtype=p.dtype, device=p.device)[None]
        packed[f"{key}_mask"] = torch.ones((1, len(arr)), dtype=torch.bool, device=p.device)
    return sdf_torch_rows(p.reshape(1, -1, 3), packed).reshape(p.shape[:-1])


def pack_rows(cuboids, n_cub, cylinders, n_cyl, spheres, n_sph) -> dict[str, torch.Tensor]:
    """Dataset rows (``cuboids (N, P, 10)`` centre, size, quaternion; ``cylinders (N, Q, 9)``
    centre, radius, height, quaternion; ``spheres (N, S, 4)``; counts ``(N,)``) -> padded
    float32 tensors in the layout of :class:`Scene3D` plus masks, for :func:`sdf_torch_rows`."""
    import torch

    n = len(cuboids)
    cub = np.zeros(cuboids.shape[:2] + (15,))
    cyl = np.zeros(cylinders.shape[:2] + (14,))
    for i in range(n):
        for j in range(int(n_cub[i])):
            c = cuboids[i, j]
            cub[i, j] = [*c[:3], *quat_to_matrix(c[6:10]).ravel(), *(c[3:6] / 2)]
        for j in range(int(n_cyl[i])):
            c = cylinders[i, j]
            cyl[i, j] = [*c[:3], *quat_to_matrix(c[5:9]).ravel(), c[3], c[4] / 2]
    mask = lambda m, k: torch.from_numpy(np.arange(m)[None] < np.asarray(k)[:, None])  # noqa: E731
    return {
        "cuboids": torch.tensor(cub, dtype=torch.float32),
        "cuboid_mask": mask(cub.shape[1], n_cub),
        "cylinders": torch.tensor(cyl, dtype=torch.float32),
        "cylinder_mask": mask(cyl.shape[1], n_cyl),
        "spheres": torch.tensor(spheres, dtype=torch.float32),
        "sphere_mask": mask(spheres.shape[1], n_sph),
    }


def sdf_torch_rows(p: torch.Tensor, packed: dict[str, torch.Tensor]) -> torch.Tensor:
    """Signed distance of points ``p (B, M, 3)`` to each row's own scene (``packed`` from
    :func:`pack_rows`, indexed to the same ``B`` rows) -> ``(B, M)``; padding is ignored."""
    import torch

    big = torch.tensor(1e3, dtype=p.dtype, device=p.device)
    parts = []
    b = packed["cuboids"]
    if b.shape[1]:
        rot = b[..., 3:12].reshape(*b.shape[:2], 3, 3)
        loc = torch.einsum("bmpi,bpij->bmpj", p[:, :, None] - b[:, None, :, :3], rot)
        q = loc.abs() - b[:, None, :, 12:15]
        d = q.clamp(min=0).norm(dim=-1) + q.max(dim=-1).values.clamp(max=0)
        parts.append(torch.where(packed["cuboid_mask"][:, None], d, big))
    c = packed["cylinders"]
    if c.shape[1]:
        rot = c[..., 3:12].reshape(*c.shape[:2], 3, 3)
        loc = torch.einsum("bmpi,bpij->bmpj", p[:, :, None] - c[:, None, :, :3], rot)
        rad = torch.sqrt(loc[..., 0] ** 2 + loc[..., 1] ** 2 + 1e-12) - c[:, None, :, 12]
        ax = loc[..., 2].abs() - c[:, None, :, 13]
        d = torch.sqrt(rad.clamp(min=0) ** 2 + ax.clamp(min=0) ** 2 + 1e-12)
        d = d + torch.maximum(rad, ax).clamp(max=0)
        parts.append(torch.where(packed["cylinder_mask"][:, None], d, big))
    s = packed["spheres"]
    if s.shape[1]:
        d = (p[:, :, None] - s[:, None, :, :3]).norm(dim=-1) - s[:, None, :, 3]
        parts.append(torch.where(packed["sphere_mask"][:, None], d, big))
    if not parts:
        return torch.full(p.shape[:2], 1e3, dtype=p.dtype, device=p.device)
    return torch.cat(parts, dim=-1).min(dim=-1).values
