"""Franka Panda kinematics from pybullet's ``franka_panda/panda.urdf``.

The URDF is parsed once into a chain of fixed transforms; every arm joint of the Panda turns
about its local z axis, so a link frame is ``T_parent @ origin @ Rz(q_i)``. Forward
kinematics comes twice: in torch (batched, differentiable: collision cost, guidance, IK) and
as a numba kernel (validity in a planner's loop); the tests check both against pybullet.
The fingers are held open at :data:`FINGER_OPENING` (as MπNets does).
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numba as nb
import numpy as np
import torch

FINGER_OPENING = 0.04  # m, each finger
# the standard (soft) joint limits of the Franka Panda, as in the URDF's safety controller
LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
NEUTRAL = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
# the links with collision geometry, in chain order; index = link id everywhere in cdmp
LINKS = (
    "panda_link0",
    "panda_link1",
    "panda_link2",
    "panda_link3",
    "panda_link4",
    "panda_link5",
    "panda_link6",
    "panda_link7",
    "panda_hand",
    "panda_leftfinger",
    "panda_rightfinger",
)


def urdf_path() -> Path:
    """pybullet's Panda URDF (with its meshes beside it)."""
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _origin(el) -> np.ndarray:
    t = np.eye(4)
    o = el.find("origin") if el is not None else None
    if o is not None:
        t[:3, :3] = _rpy(*[float(v) for v in o.get("rpy", "0 0 0").split()])
        t[:3, 3] = [float(v) for v in o.get("xyz", "0 0 0").split()]
    return t


@dataclass(frozen=True)
class Chain:
    """``parent[l]``: the link id that link ``l`` hangs from (-1 for the base);
    ``joint[l]``: the arm joint (0..6) that turns it, or -1 when fixed to its parent;
    ``origin[l] (4, 4)``: parent frame -> link frame at zero joint angle (finger offset in);
    ``mesh_origin[l] (4, 4)``: link frame -> its collision mesh; ``mesh[l]``: the mesh file."""

    parent: np.ndarray  # (L,) int
    joint: np.ndarray  # (L,) int
    origin: np.ndarray  # (L, 4, 4)
    mesh_origin: np.ndarray  # (L, 4, 4)
    mesh: tuple[str, ...]


@functools.cache
def chain(path: str | None = None) -> Chain:
    """Parse the URDF (cached). Fixed joints without geometry (``panda_link8``) are folded
    into their children."""
    p = Path(path) if path else urdf_path()
    root = ET.parse(p).getroot()
    joints = {j.find("child").get("link"): j for j in root.findall("joint")}
    links = {lk.get("name"): lk for lk in root.findall("link")}
    arm = [f"panda_joint{i}" for i in range(1, 8)]
    L = len(LINKS)
    parent = np.full(L, -1)
    joint = np.full(L, -1)
    origin = np.tile(np.eye(4), (L, 1, 1))
    mesh_origin = np.tile(np.eye(4), (L, 1, 1))
    meshes = []
    for li, name in enumerate(LINKS):
        t = np.eye(4)
        cur = name
        while cur in joints:  # walk up through links that carry no geometry
            j = joints[cur]
            jt = _origin(j)
            if j.get("type") == "prismatic":  # fingers: held open
                slide = np.eye(4)
                slide[:3, 3] = [
                    float(v) * FINGER_OPENING for v in j.find("axis").get("xyz").split()
                ]
                jt = jt @ slide
            t = jt @ t
            par = j.find("parent").get("link")
            if j.get("name") in arm:
                joint[li] = arm.index(j.get("name"))
            if par in LINKS:
                parent[li] = LINKS.index(par)
                break
            cur = par
        origin[li] = t
        col = links[name].find("collision")
        mesh_origin[li] = _origin(col)
        meshes.append(str(p.parent / col.find("geometry/mesh").get("filename").split("//")[-1]))
    return Chain(parent, joint, origin, mesh_origin, tuple(meshes))


def fk_numpy(q: np.ndarray, ch: Chain | None = None) -> np.ndarray:
    """Reference forward kinematics: ``q (N, 7)`` -> link frames ``(N, L, 4, 4)``."""
    ch = ch or chain()
    q = np.asarray(q, dtype=np.float64).reshape(-1, 7)
    n, L = len(q), len(ch.parent)
    out = np.empty((n, L, 4, 4))
    for li in range(L):
        base = out[:, ch.parent[li]] if ch.parent[li] >= 0 else np.eye(4)[None]
        t = base @ ch.origin[li]
        if ch.joint[li] >= 0:
            a = q[:, ch.joint[li]]
            rz = np.tile(np.eye(4), (n, 1, 1))
            rz[:, 0, 0], rz[:, 0, 1] = np.cos(a), -np.sin(a)
            rz[:, 1, 0], rz[:, 1, 1] = np.sin(a), np.cos(a)
            t = t @ rz
        out[:, li] = t
    return out


@nb.njit(cache=True)
def link_frames_nb(q, origin, parent, joint, frames):
    """Fast forward kinematics of one configuration: ``q (7,)``, ``origin (L, 3, 4)`` (the
    chain's origins, last row dropped) -> ``frames (L, 3, 4)``, written in place."""
    for li in range(origin.shape[0]):
        par = parent[li]
        o = origin[li]
        if par < 0:
            for i in range(3):
                for j in range(4):
                    frames[li, i, j] = o[i, j]
        else:
            f = frames[par]
            for i in range(3):
                for j in range(4):
                    v = f[i, 0] * o[0, j] + f[i, 1] * o[1, j] + f[i, 2] * o[2, j]
                    if j == 3:
                        v += f[i, 3]
                    frames[li, i, j] = v
        jn = joint[li]
        if jn >= 0:
            c, s = np.cos(q[jn]), np.sin(q[jn])
            for i in range(3):
                a, b = frames[li, i, 0], frames[li, i, 1]
                frames[li, i, 0] = a * c + b * s
                frames[li, i, 1] = -a * s + b * c


class TorchFK(torch.nn.Module):
    """Batched differentiable forward kinematics: ``q (..., 7)`` -> ``(..., L, 4, 4)``."""

    def __init__(self, ch: Chain | None = None):
        super().__init__()
        ch = ch or chain()
        self.parent = [int(v) for v in ch.parent]
        self.joint = [int(v) for v in ch.joint]
        self.register_buffer("origin", torch.as_tensor(ch.origin))

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        shape = q.shape[:-1]
        q = q.reshape(-1, 7)
        origin = self.origin.to(q.dtype)
        n = q.shape[0]
        frames: list[torch.Tensor] = []
        zero, one = torch.zeros_like(q[:, 0]), torch.ones_like(q[:, 0])
        for li, (par, j) in enumerate(zip(self.parent, self.joint)):
            t = origin[li].expand(n, 4, 4) if par < 0 else frames[par] @ origin[li]
            if j >= 0:
                c, s = torch.cos(q[:, j]), torch.sin(q[:, j])
                rz = torch.stack(
                    [
                        c,
                        -s,
                        zero,
                        zero,
                        s,
                        c,
                        zero,
                        zero,
                        zero,
                        zero,
                        one,
                        zero,
                        zero,
                        zero,
                        zero,
                        one,
                    ],
                    dim=-1,
                ).reshape(n, 4, 4)
                t = t @ rz
            frames.append(t)
        return torch.stack(frames, dim=1).reshape(*shape, len(frames), 4, 4)
