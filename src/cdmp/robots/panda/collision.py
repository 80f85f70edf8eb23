"""Panda validity: the sphere model against a packed 3D scene and against itself.

Fast path: one numba kernel per batch (forward kinematics, sphere centres, scene distance
with an early exit, self-collision pairs). Reference: the same in numpy, vectorised, for the
tests. Differentiable: :class:`SphereModel` in torch for a collision cost.
"""

from __future__ import annotations

import numba as nb
import numpy as np
import torch

from cdmp.geometry.shapes3d import Scene3D, point_sdf, sdf_np, sdf_torch
from cdmp.robots.panda.kinematics import LOWER, UPPER, TorchFK, chain, fk_numpy
from cdmp.robots.panda.spheres import pairs, spheres


@nb.njit(cache=True)
def _sphere_centres(q, origin, parent, joint, s_link, s_local, frames, out):
    """Link frames ``frames (L, 3, 4)`` and world sphere centres ``out (S, 3)`` for ``q (7,)``."""
    n_links = origin.shape[0]
    for li in range(n_links):
        par = parent[li]
        o = origin[li]
        t = np.empty((3, 4))
        if par < 0:
            for i in range(3):
                for j in range(4):
                    t[i, j] = o[i, j]
        else:
            f = frames[par]
            for i in range(3):
                for j in range(4):
                    v = f[i, 0] * o[0, j] + f[i, 1] * o[1, j] + f[i, 2] * o[2, j]
                    if j == 3:
                        v += f[i, 3]
                    t[i, j] = v
        jn = joint[li]
        if jn >= 0:
            c, s = np.cos(q[jn]), np.sin(q[jn])
            for i in range(3):
                a, b = t[i, 0], t[i, 1]
                t[i, 0] = a * c + b * s
                t[i, 1] = -a * s + b * c
        frames[li] = t
    for k in range(s_link.shape[0]):
        f = frames[s_link[k]]
        x, y, z = s_local[k, 0], s_local[k, 1], s_local[k, 2]
        for i in range(3):
            out[k, i] = f[i, 0] * x + f[i, 1] * y + f[i, 2] * z + f[i, 3]


@nb.njit(cache=True)
def _valid_one(
    q, origin, parent, joint, s_link, s_local, prs, cub, cyl, sph, lo, hi, margin, frames, w
):
    for j in range(7):
        if q[j] < lo[j] or q[j] > hi[j]:
            return False
    _sphere_centres(q, origin, parent, joint, s_link, s_local, frames, w)
    for k in range(s_link.shape[0]):
        r = s_local[k, 3] + margin
        if point_sdf(w[k, 0], w[k, 1], w[k, 2], cub, cyl, sph, r) < r:
            return False
    for p in range(prs.shape[0]):
        a, b = prs[p, 0], prs[p, 1]
        dx, dy, dz = w[a, 0] - w[b, 0], w[a, 1] - w[b, 1], w[a, 2] - w[b, 2]
        rr = s_local[a, 3] + s_local[b, 3]
        if dx * dx + dy * dy + dz * dz < rr * rr:
            return False
    return True


@nb.njit(cache=True)
def states_valid_nb(qs, origin, parent, joint, s_link, s_local, prs, cub, cyl, sph, lo, hi, margin):
    n = qs.shape[0]
    out = np.empty(n, dtype=np.bool_)
    frames = np.empty((origin.shape[0], 3, 4))
    w = np.empty((s_link.shape[0], 3))
    for i in range(n):
        out[i] = _valid_one(
            qs[i],
            origin,
            parent,
            joint,
            s_link,
            s_local,
            prs,
            cub,
            cyl,
            sph,
            lo,
            hi,
            margin,
            frames,
            w,
        )
    return out


@nb.njit(cache=True)
def motions_valid_nb(
    qa, qb, res, origin, parent, joint, s_link, s_local, prs, cub, cyl, sph, lo, hi, margin
):
    """Straight joint-space motions, checked at ``res`` rad (max over joints) and at both ends."""
    n = qa.shape[0]
    out = np.empty(n, dtype=np.bool_)
    frames = np.empty((origin.shape[0], 3, 4))
    w = np.empty((s_link.shape[0], 3))
    q = np.empty(7)
    for i in range(n):
        d = 0.0
        for j in range(7):
            d = max(d, abs(qb[i, j] - qa[i, j]))
        steps = max(1, int(np.ceil(d / res)))
        ok = True
        for k in range(steps + 1):
            t = k / steps
            for j in range(7):
                q[j] = qa[i, j] + t * (qb[i, j] - qa[i, j])
            if not _valid_one(
                q,
                origin,
                parent,
                joint,
                s_link,
                s_local,
                prs,
                cub,
                cyl,
                sph,
                lo,
                hi,
                margin,
                frames,
                w,
            ):
                ok = False
                break
        out[i] = ok
    return out


class PandaModel:
    """The sphere model's constant arrays (shared by every checker)."""

    def __init__(self):
        ch = chain()
        self.origin = np.ascontiguousarray(ch.origin[:, :3, :])
        self.parent = ch.parent.astype(np.int64)
        self.joint = ch.joint.astype(np.int64)
        link, xyzr = spheres()
        self.s_link = link.astype(np.int64)
        self.s_local = np.ascontiguousarray(xyzr)
        self.pairs = pairs()
        self.lower, self.upper = LOWER.copy(), UPPER.copy()

    def centres_np(self, q: np.ndarray) -> np.ndarray:
        """Reference: world sphere centres ``(N, S, 3)`` for ``q (N, 7)``."""
        f = fk_numpy(q)[:, self.s_link]
        return np.einsum("nsij,sj->nsi", f[:, :, :3, :3], self.s_local[:, :3]) + f[:, :, :3, 3]

    def states_valid_np(self, scene: Scene3D, q: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Reference validity of ``q (N, 7)`` -> ``(N,)`` (slow, clear)."""
        q = np.asarray(q, dtype=np.float64).reshape(-1, 7)
        w = self.centres_np(q)
        r = self.s_local[:, 3]
        env = (sdf_np(scene, w.reshape(-1, 3)).reshape(len(q), -1) >= r + margin).all(axis=1)
        a, b = self.pairs[:, 0], self.pairs[:, 1]
        self_ok = (np.linalg.norm(w[:, a] - w[:, b], axis=-1) >= r[a] + r[b]).all(axis=1)
        lim = np.all((q >= self.lower) & (q <= self.upper), axis=1)
        return env & self_ok & lim


class SphereModel(torch.nn.Module):
    """Differentiable collision cost of configurations against a scene and the arm itself."""

    def __init__(self, model: PandaModel | None = None):
        super().__init__()
        m = model or PandaModel()
        self.fk = TorchFK()
        self.register_buffer("s_local", torch.as_tensor(m.s_local))
        self.s_link = torch.as_tensor(m.s_link)
        self.pairs = torch.as_tensor(m.pairs)

    def centres(self, q: torch.Tensor) -> torch.Tensor:
        """``q (..., 7)`` -> world sphere centres ``(..., S, 3)``."""
        f = self.fk(q)[..., self.s_link, :, :]
        loc = self.s_local[:, :3].to(q.dtype)
        return torch.einsum("...sij,sj->...si", f[..., :3, :3], loc) + f[..., :3, 3]

    def cost(self, scene: Scene3D, q: torch.Tensor, margin: float = 0.0) -> torch.Tensor:
        """Sum of sphere penetrations (m, with ``margin``) per configuration: ``(...,)``."""
        w = self.centres(q)
        r = self.s_local[:, 3].to(q.dtype)
        env = torch.relu(r + margin - sdf_torch(scene, w)).sum(-1)
        a, b = self.pairs[:, 0], self.pairs[:, 1]
        gap = (w[..., a, :] - w[..., b, :]).norm(dim=-1) - r[a] - r[b]
        return env + torch.relu(-gap).sum(-1)
