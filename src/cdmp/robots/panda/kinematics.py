"""Franka Panda kinematics, from its robot description (:mod:`cdmp.robots.urdf`).

The default description is the one MoveIt's Panda configuration uses, as MotionBenchMaker and
VAMP ship it (``assets/robots/panda/``: URDF, collision meshes, SRDF; Apache-2.0, see the
README there); ``legacy`` is pybullet's ``franka_panda/panda.urdf`` with the fingers held open
at :data:`FINGER_OPENING`, the model cdmp used first. The description becomes a chain of
fixed transforms and joint motions; forward kinematics comes three times: numpy
(reference), torch (batched, differentiable: collision cost, guidance) and a numba kernel
(validity in a planner's loop); the tests check them against each other and pybullet.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numba as nb
import numpy as np
import torch

from cdmp.robots.urdf import PRISMATIC, REVOLUTE_Z, ArmDescription, load_arm

FINGER_OPENING = 0.04  # m, each finger (the legacy description)
NEUTRAL = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
ARM_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
DESCRIPTIONS = ("moveit", "legacy")  # the Panda descriptions cdmp ships or finds
# what `panda` means when a problem names no description: the model the bundled Panda
# checkpoints and datasets were made with, until they are remade with MoveIt's
DEFAULT_DESCRIPTION = "moveit"


def asset_dir() -> Path:
    """The bundled MoveIt/MotionBenchMaker Panda description."""
    return Path(str(resources.files("cdmp") / "assets" / "robots" / "panda"))


def urdf_path(which: str = DEFAULT_DESCRIPTION) -> Path:
    """The URDF of a Panda description (with its meshes beside it)."""
    if which == "legacy":
        import pybullet_data

        return Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
    return asset_dir() / "panda.urdf"


@functools.cache
def description(which=DEFAULT_DESCRIPTION) -> ArmDescription:
    """A Panda description by name (:data:`DESCRIPTIONS`), or another arm's
    (:class:`cdmp.robots.description.ArmFiles`), parsed once."""
    if not isinstance(which, str):
        from cdmp.robots.description import arm_description

        return arm_description(which)
    if which == "moveit":
        return load_arm(urdf_path("moveit"), asset_dir() / "panda.srdf", name="panda")
    if which == "legacy":
        held = {"panda_finger_joint1": FINGER_OPENING, "panda_finger_joint2": FINGER_OPENING}
        # the soft limits of its safety controllers, as cdmp used first
        return load_arm(urdf_path("legacy"), None, held, "panda-legacy", ARM_JOINTS, True)
    raise KeyError(f"unknown Panda description {which!r} ({', '.join(DESCRIPTIONS)})")


DEFAULT = description()
LINKS = DEFAULT.links  # the links with collision geometry, in chain order: link ids
LOWER, UPPER = DEFAULT.lower, DEFAULT.upper  # the URDF's (soft) joint limits


@dataclass(frozen=True)
class Chain:
    """The kinematic arrays of a description (:mod:`cdmp.robots.urdf`): ``parent (L,)``,
    ``joint (L,)`` (-1: not driven), ``origin (L, 4, 4)``, ``kind (L,)``, ``axis (L, 3)``,
    ``scale, offset (L,)``; per link its first collision mesh ``mesh[l]`` and
    ``mesh_origin[l] (4, 4)`` (link frame -> mesh)."""

    parent: np.ndarray
    joint: np.ndarray
    origin: np.ndarray
    kind: np.ndarray
    axis: np.ndarray
    scale: np.ndarray
    offset: np.ndarray
    mesh_origin: np.ndarray
    mesh: tuple[str | None, ...]

    def arrays(self) -> tuple:
        """What the numba kernels take: ``(origin (L, 3, 4), parent, joint, kind, axis,
        scale, offset)``."""
        return (
            np.ascontiguousarray(self.origin[:, :3, :]),
            self.parent.astype(np.int64),
            self.joint.astype(np.int64),
            self.kind.astype(np.int64),
            np.ascontiguousarray(self.axis, dtype=np.float64),
            np.ascontiguousarray(self.scale, dtype=np.float64),
            np.ascontiguousarray(self.offset, dtype=np.float64),
        )


def chain_of(d: ArmDescription) -> Chain:
    mesh_origin, meshes = [], []
    for geoms in d.geometry:
        m = next((g for g in geoms if g.kind == "mesh"), None)
        mesh_origin.append(m.origin if m else np.eye(4))
        meshes.append(m.filename if m else None)
    return Chain(d.parent, d.joint, d.origin, d.kind, d.axis, d.scale, d.offset,
                 np.array(mesh_origin), tuple(meshes))  # fmt: skip


@functools.cache
def chain(which=DEFAULT_DESCRIPTION) -> Chain:
    return chain_of(description(which))


def fk_numpy(q: np.ndarray, ch: Chain | None = None) -> np.ndarray:
    """Reference forward kinematics: ``q (N, dof)`` -> link frames ``(N, L, 4, 4)``."""
    from cdmp.robots.urdf import fk

    return fk(ch or chain(), q)


@nb.njit(cache=True, inline="always")
def joint_axis_nb(f, kind, axis):
    """A joint's axis in the world from its link's frame ``f (3, 4)`` (placed after the
    joint's own motion, which leaves the axis fixed): the frame's z for a revolute joint
    about z (``kind`` 1), else the frame's rotation of ``axis (3,)`` -> ``(x, y, z)``."""
    if kind == 1:
        return f[0, 2], f[1, 2], f[2, 2]
    return (f[0, 0] * axis[0] + f[0, 1] * axis[1] + f[0, 2] * axis[2],
            f[1, 0] * axis[0] + f[1, 1] * axis[1] + f[1, 2] * axis[2],
            f[2, 0] * axis[0] + f[2, 1] * axis[1] + f[2, 2] * axis[2])  # fmt: skip


@nb.njit(cache=True)
def link_frames_nb(q, origin, parent, joint, kind, axis, scale, offset, frames):
    """Fast forward kinematics of one configuration: ``q (dof,)`` and the chain's arrays
    (:meth:`Chain.arrays`; ``origin (L, 3, 4)``, last row dropped) -> ``frames (L, 3, 4)``,
    written in place."""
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
        if jn < 0:
            continue
        v = scale[li] * q[jn] + offset[li]
        k = kind[li]
        if k == 1:  # revolute about z: the fast path
            c, s = np.cos(v), np.sin(v)
            for i in range(3):
                a, b = frames[li, i, 0], frames[li, i, 1]
                frames[li, i, 0] = a * c + b * s
                frames[li, i, 1] = -a * s + b * c
        elif k == 2:  # revolute about a unit axis: R = I + sin K + (1 - cos) K^2
            ax, ay, az = axis[li, 0], axis[li, 1], axis[li, 2]
            c, s = np.cos(v), np.sin(v)
            t = 1.0 - c
            r00, r01, r02 = c + t * ax * ax, t * ax * ay - s * az, t * ax * az + s * ay
            r10, r11, r12 = t * ax * ay + s * az, c + t * ay * ay, t * ay * az - s * ax
            r20, r21, r22 = t * ax * az - s * ay, t * ay * az + s * ax, c + t * az * az
            for i in range(3):
                a, b, d = frames[li, i, 0], frames[li, i, 1], frames[li, i, 2]
                frames[li, i, 0] = a * r00 + b * r10 + d * r20
                frames[li, i, 1] = a * r01 + b * r11 + d * r21
                frames[li, i, 2] = a * r02 + b * r12 + d * r22
        elif k == 3:  # prismatic along a unit axis
            for i in range(3):
                frames[li, i, 3] += v * (
                    frames[li, i, 0] * axis[li, 0]
                    + frames[li, i, 1] * axis[li, 1]
                    + frames[li, i, 2] * axis[li, 2]
                )


class TorchFK(torch.nn.Module):
    """Batched differentiable forward kinematics: ``q (..., dof)`` -> ``(..., L, 4, 4)``."""

    def __init__(self, ch: Chain | None = None):
        super().__init__()
        ch = ch or chain()
        self.parent = [int(v) for v in ch.parent]
        self.joint = [int(v) for v in ch.joint]
        self.kind = [int(v) for v in ch.kind]
        self.dof = int(ch.joint.max()) + 1
        self.register_buffer("origin", torch.as_tensor(ch.origin))
        self.register_buffer("axis", torch.as_tensor(ch.axis))
        self.scale = [float(v) for v in ch.scale]
        self.offset = [float(v) for v in ch.offset]

    def _motion(self, li: int, v: torch.Tensor) -> torch.Tensor:
        n = v.shape[0]
        eye = torch.eye(4, dtype=v.dtype, device=v.device).expand(n, 4, 4).clone()
        a = self.axis[li].to(v.dtype)
        if self.kind[li] == PRISMATIC:
            eye[:, :3, 3] = v[:, None] * a
            return eye
        k = torch.zeros(3, 3, dtype=v.dtype, device=v.device)
        k[0, 1], k[0, 2], k[1, 0], k[1, 2], k[2, 0], k[2, 1] = -a[2], a[1], a[2], -a[0], -a[1], a[0]
        s, c = torch.sin(v)[:, None, None], torch.cos(v)[:, None, None]
        eye[:, :3, :3] = torch.eye(3, dtype=v.dtype, device=v.device) + s * k + (1 - c) * (k @ k)
        return eye

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        shape = q.shape[:-1]
        q = q.reshape(-1, self.dof)
        origin = self.origin.to(q.dtype)
        n = q.shape[0]
        frames: list[torch.Tensor] = []
        zero, one = torch.zeros_like(q[:, 0]), torch.ones_like(q[:, 0])
        for li, (par, j) in enumerate(zip(self.parent, self.joint)):
            t = origin[li].expand(n, 4, 4) if par < 0 else frames[par] @ origin[li]
            if j >= 0:
                v = self.scale[li] * q[:, j] + self.offset[li]
                if self.kind[li] == REVOLUTE_Z:
                    c, s = torch.cos(v), torch.sin(v)
                    rz = torch.stack(
                        [c, -s, zero, zero, s, c, zero, zero, zero, zero, one, zero,
                         zero, zero, zero, one],
                        dim=-1,
                    ).reshape(n, 4, 4)  # fmt: skip
                    t = t @ rz
                else:
                    t = t @ self._motion(li, v)
            frames.append(t)
        return torch.stack(frames, dim=1).reshape(*shape, len(frames), 4, 4)
