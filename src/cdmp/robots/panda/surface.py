"""Points on the Panda's surface, as a depth camera sees the robot (MπNets' robot points):
a fixed, area-weighted set of points per link hull (link frames), moved by forward
kinematics."""

from __future__ import annotations

import functools

import numpy as np

from cdmp.robots.panda.kinematics import fk_numpy
from cdmp.robots.panda.spheres import hull_surface_points, link_hulls


@functools.cache
def _robot_surface(n: int = 4096, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A fixed set of ``n`` points on the link hulls (link frames): ``(link (n,), xyz (n, 3))``."""
    rng = np.random.default_rng(seed)
    hulls = link_hulls()
    area = np.array([h.area for h in hulls])
    counts = rng.multinomial(n, area / area.sum())
    link = np.concatenate([np.full(c, i) for i, c in enumerate(counts)])
    xyz = np.concatenate([hull_surface_points(h, c, rng) for h, c in zip(hulls, counts)])
    return link, xyz


def robot_points(q: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points on the Panda's surface at ``q (7,)`` -> ``(n, 3)``."""
    link, xyz = _robot_surface()
    pick = rng.choice(len(link), n, replace=n > len(link))
    f = fk_numpy(np.asarray(q)[None])[0][link[pick]]
    return np.einsum("nij,nj->ni", f[:, :3, :3], xyz[pick]) + f[:, :3, 3]


def robot_points_rows(q: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """:func:`robot_points` for many configurations ``q (P, 7)`` -> ``(P, n, 3)``."""
    link, xyz = _robot_surface()
    if n <= len(link):  # without replacement, as robot_points
        pick = np.argsort(rng.random((len(q), len(link))), axis=1)[:, :n]
    else:
        pick = rng.integers(0, len(link), (len(q), n))
    f = fk_numpy(q)  # (P, L, 4, 4)
    fr = f[np.arange(len(q))[:, None], link[pick]]  # (P, n, 4, 4)
    return np.einsum("pnij,pnj->pni", fr[..., :3, :3], xyz[pick]) + fr[..., :3, 3]


def moving_links(ch=None) -> np.ndarray:
    """``(L,)`` bool: the links some joint moves (MπNets leaves the others, the base, out of
    its losses: no prediction moves them)."""
    from cdmp.robots.panda.kinematics import chain

    ch = ch or chain()
    moving = np.zeros(len(ch.parent), dtype=bool)
    for li, (par, j) in enumerate(zip(ch.parent, ch.joint)):
        moving[li] = j >= 0 or (par >= 0 and moving[par])
    return moving


class SurfacePoints:
    """MπNets' loss points: a fixed set of ``n`` points on the moving links' hulls, moved by
    differentiable forward kinematics: ``q (..., 7)`` (radians, torch) -> ``(..., n, 3)``
    (metres). The same points at two configurations can be compared point by point."""

    def __init__(self, n: int = 1024, seed: int = 1):
        import torch

        from cdmp.robots.panda.kinematics import TorchFK

        link, xyz = _robot_surface()
        rng = np.random.default_rng(seed)
        keep = np.nonzero(moving_links()[link])[0]
        pick = rng.choice(keep, n, replace=n > len(keep))
        self.fk = TorchFK()
        self.link = torch.as_tensor(link[pick])
        self.xyz = torch.as_tensor(xyz[pick])

    def to(self, device) -> SurfacePoints:
        """These points' kinematics on ``device`` (for a loss computed there)."""
        self.fk = self.fk.to(device)
        self.link, self.xyz = self.link.to(device), self.xyz.to(device)
        return self

    def __call__(self, q):
        f = self.fk(q.double())[..., self.link, :, :]
        p = self.xyz.to(f.dtype)
        return (f[..., :3, :3] @ p[..., None])[..., 0] + f[..., :3, 3]
