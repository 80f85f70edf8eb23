"""Batched damped-least-squares inverse kinematics of the Panda's grasp frame.

The grasp frame is ``panda_hand`` moved 0.105 m along its z axis (``panda_grasptarget`` of the
URDF). Many random seeds are solved at once (numpy; the geometric Jacobian from the link
frames), joint limits are enforced by clipping, and only converged solutions
that the caller's checker accepts are returned.
"""

from __future__ import annotations

import numpy as np

from cdmp.robots.panda.kinematics import LINKS, LOWER, UPPER, fk_numpy

HAND = LINKS.index("panda_hand")
JOINT_LINKS = [LINKS.index(f"panda_link{k}") for k in range(1, 8)]  # link l turns by q[l-1]
GRASP_OFFSET = 0.105


def grasp_pose(q: np.ndarray) -> np.ndarray:
    """``q (N, 7)`` -> grasp frames ``(N, 4, 4)``."""
    f = fk_numpy(q)[:, HAND]
    off = np.eye(4)
    off[2, 3] = GRASP_OFFSET
    return f @ off


def _rotvec(r: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(N, 3, 3)`` -> rotation vectors ``(N, 3)``."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(r).as_rotvec()


def _error(q: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Pose error ``(N, 6)``: position (m), orientation (rotation vector, rad)."""
    f = grasp_pose(q)
    dp = target[:, :3, 3] - f[:, :3, 3]
    dr = _rotvec(target[:, :3, :3] @ np.transpose(f[:, :3, :3], (0, 2, 1)))
    return np.concatenate([dp, dr], axis=1)


def solve(
    target: np.ndarray,
    rng: np.random.Generator,
    seeds: int = 16,
    iters: int = 80,
    damping: float = 0.05,
    pos_tol: float = 1e-3,
    rot_tol: float = 1e-2,
    accept=None,
) -> np.ndarray:
    """Configurations that put the grasp frame at ``target (4, 4)`` -> ``(M, 7)``, M <= seeds.

    ``accept(q (K, 7)) -> (K,) bool`` filters the converged solutions (e.g. collision-free).
    """
    q = rng.uniform(LOWER, UPPER, (seeds, 7))
    tgt = np.broadcast_to(target, (seeds, 4, 4))
    done = np.zeros(seeds, dtype=bool)
    for _ in range(iters):
        act = ~done
        f = fk_numpy(q[act])
        g = f[:, HAND].copy()
        g[:, :3, 3] += GRASP_OFFSET * g[:, :3, 2]
        t = tgt[act]
        e = np.concatenate(
            [
                t[:, :3, 3] - g[:, :3, 3],
                _rotvec(t[:, :3, :3] @ np.transpose(g[:, :3, :3], (0, 2, 1))),
            ],
            axis=1,
        )
        conv = (np.linalg.norm(e[:, :3], axis=1) < pos_tol) & (
            np.linalg.norm(e[:, 3:], axis=1) < rot_tol
        )
        done[np.nonzero(act)[0][conv]] = True
        if done.all():
            break
        # geometric Jacobian: joint j turns about the z axis of the link it drives
        fj = f[:, JOINT_LINKS]
        z = fj[:, :, :3, 2]  # (n, 7, 3)
        o = fj[:, :, :3, 3]
        jac = np.concatenate([np.cross(z, g[:, None, :3, 3] - o), z], axis=2).transpose(0, 2, 1)
        jjt = jac @ jac.transpose(0, 2, 1) + damping**2 * np.eye(6)
        dq = (jac.transpose(0, 2, 1) @ np.linalg.solve(jjt, e[..., None]))[..., 0]
        step = np.abs(dq).max(axis=1, keepdims=True)
        dq = dq * np.minimum(1.0, 0.3 / np.maximum(step, 1e-12))  # at most 0.3 rad a step
        dq[conv] = 0.0
        q[act] = np.clip(q[act] + dq, LOWER, UPPER)
    e = _error(q, tgt)
    ok = (np.linalg.norm(e[:, :3], axis=1) < pos_tol) & (np.linalg.norm(e[:, 3:], axis=1) < rot_tol)
    q = q[ok]
    if accept is not None and len(q):
        q = q[accept(q)]
    return q
