"""Batched damped-least-squares inverse kinematics of the Panda's grasp frame.

The grasp frame is ``panda_hand`` moved 0.105 m along its z axis (``panda_grasptarget`` of the
URDF). Many random seeds are solved at once (numpy; the geometric Jacobian from the link
frames), joint limits are enforced by clipping, and only converged solutions
that the caller's checker accepts are returned. :func:`solve` runs a numba kernel, one seed
after another; ``solve(..., reference=True)`` the same iteration in batched numpy (the tests
check one against the other).
"""

from __future__ import annotations

import functools

import numba as nb
import numpy as np

from cdmp.robots.panda.kinematics import LINKS, LOWER, UPPER, chain, fk_numpy, link_frames_nb

HAND = LINKS.index("panda_hand")
JOINT_LINKS = [LINKS.index(f"panda_link{k}") for k in range(1, 8)]  # link l turns by q[l-1]
GRASP_OFFSET = 0.105


def grasp_pose(q: np.ndarray) -> np.ndarray:
    """``q (N, 7)`` -> grasp frames ``(N, 4, 4)``."""
    f = fk_numpy(q)[:, HAND]
    off = np.eye(4)
    off[2, 3] = GRASP_OFFSET
    return f @ off


def arm_skeleton(q: np.ndarray) -> np.ndarray:
    """Points along the arm for ``q (7,)``: link origins then the grasp point ``(L + 1, 3)``."""
    f = fk_numpy(q[None])[0]
    return np.vstack([f[:9, :3, 3], grasp_pose(q[None])[0, :3, 3]])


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


def _solve_numpy(q, target, iters, damping, pos_tol, rot_tol) -> np.ndarray:
    """Reference of :func:`_solve_nb`: all seeds ``q (S, 7)`` at once (in place) ->
    converged ``(S,)``."""
    seeds = len(q)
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
    return (np.linalg.norm(e[:, :3], axis=1) < pos_tol) & (
        np.linalg.norm(e[:, 3:], axis=1) < rot_tol
    )


@nb.njit(cache=True)
def _log_rotation(r, out):
    """Rotation vector of ``r (3, 3)`` into ``out (3,)`` (robust near 0 and pi)."""
    c = min(1.0, max(-1.0, 0.5 * (r[0, 0] + r[1, 1] + r[2, 2] - 1.0)))
    th = np.arccos(c)
    vx, vy, vz = r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]
    if th < 1e-7:
        out[0], out[1], out[2] = 0.5 * vx, 0.5 * vy, 0.5 * vz
    elif np.pi - th < 1e-4:  # the axis from the symmetric part, its sign from the skew one
        k = 0
        for i in range(1, 3):
            if r[i, i] > r[k, k]:
                k = i
        a = np.empty(3)
        a[k] = np.sqrt(max(0.0, 0.5 * (r[k, k] + 1.0)))
        for i in range(3):
            if i != k:
                a[i] = (r[k, i] + r[i, k]) / (4.0 * a[k])
        v = (vx, vy, vz)
        if a[0] * v[0] + a[1] * v[1] + a[2] * v[2] < 0:
            a = -a
        n = np.sqrt(a[0] ** 2 + a[1] ** 2 + a[2] ** 2)
        for i in range(3):
            out[i] = th * a[i] / n
    else:
        f = th / (2.0 * np.sin(th))
        out[0], out[1], out[2] = f * vx, f * vy, f * vz


@nb.njit(cache=True)
def _solve_nb(
    q,
    target,
    origin,
    parent,
    joint,
    kind,
    axis,
    jscale,
    joffset,
    hand,
    joint_links,
    iters,
    damping,
    pos_tol,
    rot_tol,
    lo,
    hi,
):
    """Damped least squares from each row of ``q (S, 7)`` (in place) -> converged ``(S,)``."""
    frames = np.empty((origin.shape[0], 3, 4))
    e = np.empty(6)
    rerr = np.empty((3, 3))
    jac = np.empty((6, 7))
    a = np.empty((6, 6))
    y = np.empty(6)
    dq = np.empty(7)
    g = np.empty(3)
    ok = np.zeros(q.shape[0], dtype=np.bool_)
    for s in range(q.shape[0]):
        qs = q[s]
        for it in range(iters + 1):
            link_frames_nb(qs, origin, parent, joint, kind, axis, jscale, joffset, frames)
            h = frames[hand]
            for i in range(3):
                g[i] = h[i, 3] + GRASP_OFFSET * h[i, 2]
                e[i] = target[i, 3] - g[i]
            for i in range(3):  # target rotation times the hand's transposed
                for j in range(3):
                    rerr[i, j] = (
                        target[i, 0] * h[j, 0] + target[i, 1] * h[j, 1] + target[i, 2] * h[j, 2]
                    )
            _log_rotation(rerr, e[3:])
            if (
                np.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2) < pos_tol
                and np.sqrt(e[3] ** 2 + e[4] ** 2 + e[5] ** 2) < rot_tol
            ):
                ok[s] = True
                break
            if it == iters:
                break
            for j in range(7):  # geometric Jacobian: joint j turns about its link's z axis
                f = frames[joint_links[j]]
                z0, z1, z2 = f[0, 2], f[1, 2], f[2, 2]
                d0, d1, d2 = g[0] - f[0, 3], g[1] - f[1, 3], g[2] - f[2, 3]
                jac[0, j] = z1 * d2 - z2 * d1
                jac[1, j] = z2 * d0 - z0 * d2
                jac[2, j] = z0 * d1 - z1 * d0
                jac[3, j], jac[4, j], jac[5, j] = z0, z1, z2
            for i in range(6):  # J J^T + damping^2 I, then its Cholesky factor in place
                for k in range(i + 1):
                    v = 0.0
                    for j in range(7):
                        v += jac[i, j] * jac[k, j]
                    a[i, k] = v + (damping * damping if i == k else 0.0)
            for i in range(6):
                for k in range(i + 1):
                    v = a[i, k]
                    for m in range(k):
                        v -= a[i, m] * a[k, m]
                    a[i, k] = np.sqrt(v) if i == k else v / a[k, k]
            for i in range(6):  # forward then back substitution: y = (J J^T + d^2 I)^-1 e
                v = e[i]
                for m in range(i):
                    v -= a[i, m] * y[m]
                y[i] = v / a[i, i]
            for i in range(5, -1, -1):
                v = y[i]
                for m in range(i + 1, 6):
                    v -= a[m, i] * y[m]
                y[i] = v / a[i, i]
            step = 0.0
            for j in range(7):
                v = 0.0
                for i in range(6):
                    v += jac[i, j] * y[i]
                dq[j] = v
                step = max(step, abs(v))
            scale = min(1.0, 0.3 / max(step, 1e-12))  # at most 0.3 rad a step
            for j in range(7):
                qs[j] = min(hi[j], max(lo[j], qs[j] + scale * dq[j]))
    return ok


@functools.cache
def _chain_arrays():
    return chain().arrays(), np.asarray(JOINT_LINKS, dtype=np.int64)


def solve(
    target: np.ndarray,
    rng: np.random.Generator,
    seeds: int = 16,
    iters: int = 80,
    damping: float = 0.05,
    pos_tol: float = 1e-3,
    rot_tol: float = 1e-2,
    accept=None,
    reference: bool = False,
) -> np.ndarray:
    """Configurations that put the grasp frame at ``target (4, 4)`` -> ``(M, 7)``, M <= seeds.

    ``accept(q (K, 7)) -> (K,) bool`` filters the converged solutions (e.g. collision-free).
    ``reference``: iterate in batched numpy instead of the numba kernel (the same seeds and
    iteration, ~25x slower; for tests and benchmarks).
    """
    q = rng.uniform(LOWER, UPPER, (seeds, 7))
    t = np.ascontiguousarray(target, dtype=np.float64)
    if reference:
        ok = _solve_numpy(q, t, iters, damping, pos_tol, rot_tol)
    else:
        kin, jl = _chain_arrays()
        ok = _solve_nb(q, t, *kin, HAND, jl, iters, damping, pos_tol, rot_tol, LOWER, UPPER)
    q = q[ok]
    if accept is not None and len(q):
        q = q[accept(q)]
    return q
