"""Panda validity: the sphere model against a packed 3D scene and against itself.

Fast path: one numba kernel per batch (forward kinematics, sphere centres, scene distance
with an early exit, self-collision pairs). Reference: the same in numpy, vectorised, for the
tests. Differentiable: :class:`SphereModel` in torch for a collision cost.
"""

from __future__ import annotations

import functools

import numba as nb
import numpy as np
import torch

from cdmp.geometry.shapes3d import Scene3D, obstacle_sdf, sdf_np, sdf_torch
from cdmp.robots.panda.kinematics import (
    DEFAULT_DESCRIPTION,
    TorchFK,
    asset_dir,
    chain,
    description,
    fk_numpy,
    link_frames_nb,
)
from cdmp.robots.panda.speeds import _disp, _lasts, motion_growth_nb, speeds_at_nb
from cdmp.robots.panda.spheres import pairs, spheres
from cdmp.robots.urdf import spheres_from_urdf


@nb.njit(cache=True)
def _sphere_centres(q, origin, parent, joint, kind, axis, scale, offset, s_link, s_local, frames,
                    out):  # fmt: skip
    """Link frames ``frames (L, 3, 4)`` and world sphere centres ``out (S, 3)`` for
    ``q (dof,)``."""
    link_frames_nb(q, origin, parent, joint, kind, axis, scale, offset, frames)
    for k in range(s_link.shape[0]):
        f = frames[s_link[k]]
        x, y, z = s_local[k, 0], s_local[k, 1], s_local[k, 2]
        for i in range(3):
            out[k, i] = f[i, 0] * x + f[i, 1] * y + f[i, 2] * z + f[i, 3]


@nb.njit(cache=True)
def _link_ball_at(f, ball, out):
    """A link's bounding ball ``ball (4,)`` (link frame) placed by its frame ``f (3, 4)``:
    the world centre, also written to ``out (3,)``."""
    bx, by, bz = ball[0], ball[1], ball[2]
    cx = f[0, 0] * bx + f[0, 1] * by + f[0, 2] * bz + f[0, 3]
    cy = f[1, 0] * bx + f[1, 1] * by + f[1, 2] * bz + f[1, 3]
    cz = f[2, 0] * bx + f[2, 1] * by + f[2, 2] * bz + f[2, 3]
    out[0], out[1], out[2] = cx, cy, cz
    return cx, cy, cz


@nb.njit(cache=True)
def _link_end(s_link, k0, li):
    """One past the last sphere of link ``li``, its first at ``k0`` (spheres sorted by link)."""
    k1 = k0
    while k1 < s_link.shape[0] and s_link[k1] == li:
        k1 += 1
    return k1


@nb.njit(cache=True)
def _valid_one(
    q,
    origin,
    parent,
    joint,
    kind,
    axis,
    scale,
    offset,
    s_link,
    s_local,
    link_ball,
    prs,
    prs_start,
    cub,
    cyl,
    sph,
    bound,
    lo,
    hi,
    margin,
    frames,
    w,
    lb,
):
    for j in range(q.shape[0]):
        if q[j] < lo[j] or q[j] > hi[j]:
            return False
    _sphere_centres(q, origin, parent, joint, kind, axis, scale, offset, s_link, s_local, frames, w)
    n_obs = bound.shape[0]
    k0 = 0
    for li in range(link_ball.shape[0]):
        # the link's bounding ball (link frame) culls the obstacles far from all its spheres
        cx, cy, cz = _link_ball_at(frames[li], link_ball[li], lb[li])
        k1 = _link_end(s_link, k0, li)
        for o in range(n_obs):
            dx, dy, dz = cx - bound[o, 0], cy - bound[o, 1], cz - bound[o, 2]
            rr = link_ball[li, 3] + bound[o, 3] + margin
            if dx * dx + dy * dy + dz * dz > rr * rr:
                continue
            for k in range(k0, k1):
                r = s_local[k, 3] + margin
                ex, ey, ez = w[k, 0] - bound[o, 0], w[k, 1] - bound[o, 1], w[k, 2] - bound[o, 2]
                rb = r + bound[o, 3]
                if ex * ex + ey * ey + ez * ez > rb * rb:
                    continue
                if obstacle_sdf(o, cub, cyl, sph, w[k, 0], w[k, 1], w[k, 2]) < r:
                    return False
        k0 = k1
    # self-collision: sphere pairs grouped by link pair, culled by the links' balls
    for g in range(prs_start.shape[0] - 1):
        p0 = prs_start[g]
        if p0 == prs_start[g + 1]:
            continue
        la, lb_ = s_link[prs[p0, 0]], s_link[prs[p0, 1]]
        dx, dy, dz = lb[la, 0] - lb[lb_, 0], lb[la, 1] - lb[lb_, 1], lb[la, 2] - lb[lb_, 2]
        rr = link_ball[la, 3] + link_ball[lb_, 3]
        if dx * dx + dy * dy + dz * dz > rr * rr:
            continue
        for p in range(p0, prs_start[g + 1]):
            a, b = prs[p, 0], prs[p, 1]
            dx, dy, dz = w[a, 0] - w[b, 0], w[a, 1] - w[b, 1], w[a, 2] - w[b, 2]
            rr = s_local[a, 3] + s_local[b, 3]
            if dx * dx + dy * dy + dz * dz < rr * rr:
                return False
    return True


@nb.njit(cache=True)
def states_valid_nb(
    qs,
    origin,
    parent,
    joint,
    kind,
    axis,
    scale,
    offset,
    s_link,
    s_local,
    link_ball,
    prs,
    prs_start,
    cub,
    cyl,
    sph,
    bound,
    lo,
    hi,
    margin,
):
    n = qs.shape[0]
    out = np.empty(n, dtype=np.bool_)
    frames = np.empty((origin.shape[0], 3, 4))
    w = np.empty((s_link.shape[0], 3))
    lb = np.empty((origin.shape[0], 3))
    for i in range(n):
        out[i] = _valid_one(
            qs[i],
            origin,
            parent,
            joint,
            kind,
            axis,
            scale,
            offset,
            s_link,
            s_local,
            link_ball,
            prs,
            prs_start,
            cub,
            cyl,
            sph,
            bound,
            lo,
            hi,
            margin,
            frames,
            w,
            lb,
        )
    return out


@nb.njit(cache=True)
def _coarse_to_fine(steps):
    """``0 .. steps``, ends first, then halving strides (a colliding motion is found early;
    every state is still checked once when the motion is free)."""
    out = np.empty(steps + 1, dtype=np.int64)
    out[0], out[1] = 0, steps
    n = 2
    stride = 1
    while stride * 2 < steps:
        stride *= 2
    while stride >= 1:
        for k in range(stride, steps, 2 * stride):
            out[n] = k
            n += 1
        stride //= 2
    return out[:n]


@nb.njit(cache=True)
def motions_valid_nb(
    qa,
    qb,
    res,
    origin,
    parent,
    joint,
    kind,
    axis,
    scale,
    offset,
    s_link,
    s_local,
    link_ball,
    prs,
    prs_start,
    cub,
    cyl,
    sph,
    bound,
    lo,
    hi,
    margin,
):
    """Straight joint-space motions, checked at ``res`` rad (max over joints) and at both ends,
    coarse to fine."""
    n = qa.shape[0]
    out = np.empty(n, dtype=np.bool_)
    frames = np.empty((origin.shape[0], 3, 4))
    w = np.empty((s_link.shape[0], 3))
    lb = np.empty((origin.shape[0], 3))
    dof = qa.shape[1]
    q = np.empty(dof)
    for i in range(n):
        d = 0.0
        for j in range(dof):
            d = max(d, abs(qb[i, j] - qa[i, j]))
        steps = max(1, int(np.ceil(d / res)))
        order = _coarse_to_fine(steps)
        ok = True
        for k in order:
            t = k / steps
            for j in range(dof):
                q[j] = (1.0 - t) * qa[i, j] + t * qb[i, j]
            if not _valid_one(
                q,
                origin,
                parent,
                joint,
                kind,
                axis,
                scale,
                offset,
                s_link,
                s_local,
                link_ball,
                prs,
                prs_start,
                cub,
                cyl,
                sph,
                bound,
                lo,
                hi,
                margin,
                frames,
                w,
                lb,
            ):
                ok = False
                break
        out[i] = ok
    return out


# m: a distance table's certificate smaller than this is not used (the spheres, and the exact
# check after them, decide the pair there)
TABLE_SLACK = 1e-5


@nb.njit(cache=True)
def _certified_step(q, dq, sp, chain, kin, s_link, s_local, link_ball, prs, prs_start,
                    scene, margin, tabs, frames, w, lb, cap, tau, env_flag, self_flag):  # fmt: skip
    """How far a straight motion may go from ``q`` along ``dq`` (as a share of ``dq``) with
    every sphere certainly clear: a sphere ``k`` moves at most ``speed[k]`` per unit of the
    motion in any configuration (:attr:`PandaModel.reach`), and at most at a speed taken at
    ``q`` that grows along the motion (:mod:`cdmp.robots.panda.speeds`); a clearance ``c``
    lasts as long as either bound allows (:func:`~cdmp.robots.panda.speeds._lasts`); a pair
    of spheres closes at most at the sum of their speeds. ``sp``: ``(speed, link_speed, v0,
    link_v0, link_m0, v1, v1_r, link_v1, turn)``, all but ``v0``, ``link_v0`` and
    ``link_m0`` (written here) per motion (:func:`_speeds`). ``-1.0`` when a sphere touches the
    scene or an unsettled self pair overlaps. A link with ``link_speed`` 0 (the motion does
    not move it) is skipped: the caller settles it at the ends. Link pairs with a distance
    table (``tabs``; none: ``tab_id`` all -1) use the table's certified distance and reach
    instead of their spheres. Returns at most ``cap``.

    With ``tau > 0`` nothing is refused: a link-obstacle pair with a sphere closer than
    ``tau`` is marked in ``env_flag (L, O)`` and a self pair group with spheres closer than
    ``tau`` in ``self_flag (G,)``, and both are left out of the step (the caller bounds them
    by exact distances); the flags are cleared first."""
    origin, parent, joint, kind, axis, scale, offset = kin
    cub, cyl, sph, bound = scene
    tab_id, tab_int, tab_float, tab_dist = tabs
    collect = tau > 0.0
    if collect:
        env_flag[:, :] = False
        self_flag[:] = False
    speed, link_speed, v0, link_v0, link_m0, v1, v1_r, link_v1, turn = sp
    _sphere_centres(q, origin, parent, joint, kind, axis, scale, offset, s_link, s_local, frames, w)
    speeds_at_nb(frames, w, dq, kin, s_link, s_local, chain, turn, v0, link_v0, link_m0)
    ds = cap
    n_obs = bound.shape[0]
    k0 = 0
    for li in range(link_ball.shape[0]):
        cx, cy, cz = _link_ball_at(frames[li], link_ball[li], lb[li])
        k1 = _link_end(s_link, k0, li)
        if k1 == k0:
            continue
        lg, l0, l1 = link_speed[li], link_v0[li], link_v1[li]
        for o in range(n_obs):
            dx, dy, dz = cx - bound[o, 0], cy - bound[o, 1], cz - bound[o, 2]
            c = np.sqrt(dx * dx + dy * dy + dz * dz) - link_ball[li, 3] - bound[o, 3] - margin
            if c > 0.0 and c >= _disp(lg, l0, l1, ds):
                continue  # the whole link stays clear of this obstacle's ball
            if link_speed[li] == 0.0:
                continue  # a link this motion does not move: its ends settle it
            for k in range(k0, k1):
                r = s_local[k, 3] + margin
                ex, ey, ez = w[k, 0] - bound[o, 0], w[k, 1] - bound[o, 1], w[k, 2] - bound[o, 2]
                c = np.sqrt(ex * ex + ey * ey + ez * ez) - r - bound[o, 3]
                sg, s0, s1 = speed[k], v0[k], v1[k]
                if c <= tau or c < _disp(sg, s0, s1, ds):
                    c = obstacle_sdf(o, cub, cyl, sph, w[k, 0], w[k, 1], w[k, 2]) - r
                    if collect and c < tau:
                        env_flag[li, o] = True
                        break
                    if c <= 0.0:
                        return -1.0
                if c < _disp(sg, s0, s1, ds):
                    ds = _lasts(c, sg, s0, s1)
        k0 = k1
    for g in range(prs_start.shape[0] - 1):
        p0 = prs_start[g]
        if p0 == prs_start[g + 1]:
            continue
        la, lb_ = s_link[prs[p0, 0]], s_link[prs[p0, 1]]
        t = tab_id[la, lb_]
        if t >= 0:  # the table's distance at the nearest cell, less how far q is from it
            j0, j1, n0, n1, off = (tab_int[t, 0], tab_int[t, 1], tab_int[t, 2],
                                   tab_int[t, 3], tab_int[t, 4])  # fmt: skip
            step = tab_float[t, 2]
            x0 = (q[j0] - tab_float[t, 0]) / step
            i0 = min(max(int(np.floor(x0 + 0.5)), 0), n0 - 1)
            moved = tab_float[t, 3] * abs(x0 - i0) * step
            v = tab_float[t, 3] * abs(dq[j0])
            i1 = 0
            if j1 >= 0:
                x1 = (q[j1] - tab_float[t, 1]) / step
                i1 = min(max(int(np.floor(x1 + 0.5)), 0), n1 - 1)
                moved += tab_float[t, 4] * abs(x1 - i1) * step
                v += tab_float[t, 4] * abs(dq[j1])
            c = tab_dist[off + i0 * n1 + i1] - moved
            # a certificate that has all but run out (the march lands where it ends, to a
            # rounding: a step of 1e-17 would follow) leaves the pair to the spheres, and
            # through them to the exact distance
            if c > TABLE_SLACK:
                if c < ds * v:
                    ds = c / v
                continue  # else the spheres decide
        dx, dy, dz = lb[la, 0] - lb[lb_, 0], lb[la, 1] - lb[lb_, 1], lb[la, 2] - lb[lb_, 2]
        c = np.sqrt(dx * dx + dy * dy + dz * dz) - link_ball[la, 3] - link_ball[lb_, 3]
        # two points close at most at the sum of their speeds (and of each bound: the sum
        # of two lesser bounds is at most the lesser of their sums)
        lg, l0, l1 = (link_speed[la] + link_speed[lb_], link_v0[la] + link_v0[lb_],
                      link_v1[la] + link_v1[lb_])  # fmt: skip
        if c > 0.0 and c >= _disp(lg, l0, l1, ds):
            continue
        if link_speed[la] + link_speed[lb_] == 0.0:
            continue
        for p in range(p0, prs_start[g + 1]):
            a, b = prs[p, 0], prs[p, 1]
            dx, dy, dz = w[a, 0] - w[b, 0], w[a, 1] - w[b, 1], w[a, 2] - w[b, 2]
            c = np.sqrt(dx * dx + dy * dy + dz * dz) - s_local[a, 3] - s_local[b, 3]
            if collect and c < tau:
                self_flag[g] = True
                break
            if c <= 0.0:
                return -1.0
            vg, va, vb = speed[a] + speed[b], v0[a] + v0[b], v1[a] + v1[b]
            if c < _disp(vg, va, vb, ds):
                ds = _lasts(c, vg, va, vb)
    return ds


@nb.njit(cache=True)
def _speeds(dq, reach, growth, kin, s_link, n_links, static_ends, sp):
    """What :func:`_certified_step`'s ``sp`` holds per motion ``dq``, written in place: each
    sphere's and each link's speed bound in any configuration, and how fast the speed
    taken at a state can grow (``growth``: :attr:`PandaModel.chain_reach`)."""
    speed, link_speed, v0, link_v0, link_m0, v1, v1_r, link_v1, turn = sp
    chain, below, below_r = growth
    motion_growth_nb(dq, kin, chain, below, below_r, v1, v1_r, turn)
    link_speed[:] = 0.0
    link_v1[:] = 0.0
    for k in range(s_link.shape[0]):
        v = 0.0
        for j in range(dq.shape[0]):
            v += reach[k, j] * abs(dq[j])
        speed[k] = v if static_ends else max(v, 1e-12)
        link_speed[s_link[k]] = max(link_speed[s_link[k]], speed[k])
        link_v1[s_link[k]] = max(link_v1[s_link[k]], v1[k])
    if not static_ends:
        for li in range(n_links):
            link_speed[li] = max(link_speed[li], 1e-12)


@nb.njit(cache=True)
def _speed_arrays(n_s, n_l):
    """:func:`_certified_step`'s ``sp``, allocated for ``n_s`` spheres on ``n_l`` links."""
    return (np.empty(n_s), np.zeros(n_l), np.empty(n_s), np.zeros(n_l), np.zeros(n_l),
            np.empty(n_s), np.empty(n_s), np.zeros(n_l), np.empty(n_s))  # fmt: skip


@nb.njit(cache=True)
def certified_flags_nb(q, dq, cap, kin, s_link, s_local, link_ball, prs, prs_start, scene,
                       margin, reach, growth, tabs, tau, env_flag, self_flag, frames,
                       link_mesh):  # fmt: skip
    """:func:`_certified_step` at one state ``q (dof,)`` along ``dq``, the pairs within
    ``tau`` left to the caller (flagged in ``env_flag``, ``self_flag``; ``frames (L, 3, 4)``
    the link frames at ``q``; ``link_mesh (2, L)``: how fast every point of a link's spheres
    moves at ``q``, and how fast that can grow per unit of the motion, for the caller's
    bound on the meshes they cover): -> the share of ``dq`` the rest certifies (at most
    ``cap``)."""
    n_links = kin[0].shape[0]
    sp = _speed_arrays(s_link.shape[0], n_links)
    _speeds(dq, reach, growth, kin, s_link, n_links, True, sp)
    w = np.empty((s_link.shape[0], 3))
    lb = np.empty((n_links, 3))
    ds = _certified_step(q, dq, sp, growth[0], kin, s_link, s_local, link_ball, prs, prs_start,
                         scene, margin, tabs, frames, w, lb, cap, tau, env_flag,
                         self_flag)  # fmt: skip
    link_mesh[0, :] = sp[4]
    link_mesh[1, :] = 0.0
    for k in range(s_link.shape[0]):
        link_mesh[1, s_link[k]] = max(link_mesh[1, s_link[k]], sp[6][k])
    return ds


@nb.njit(cache=True)
def certified_reach_nb(qa, qb, s0, min_step, kin, s_link, s_local, link_ball, prs, prs_start,
                       scene, lo, hi, margin, reach, growth, tabs, static_ends):  # fmt: skip
    """Straight motions ``qa[i] -> qb[i] (N, dof)`` certified free by conservative
    advancement, from the share ``s0[i]`` of each on: from each state the motion advances as
    far as the spheres' clearance certainly lasts (:func:`_certified_step`), so nothing
    between the states it stops at can touch. -> ``(N,)``: the share certified, 1.0 for the
    whole motion, else where it stopped: a sphere touches, or the certified advance fell below
    ``min_step`` rad (largest joint), a graze that close; -1.0 for an end outside the joint
    limits (the limits are a box: a segment between ends inside stays inside). ``reach``,
    ``growth``: :attr:`PandaModel.reach`, :attr:`PandaModel.chain_reach` (the speed bounds).
    ``static_ends``: the ends are known valid (checked exactly by the caller), so what the
    motion does not move (a static link against the scene, two static links) is skipped."""
    origin = kin[0]
    n, dof = qa.shape
    out = np.empty(n)
    frames = np.empty((origin.shape[0], 3, 4))
    w = np.empty((s_link.shape[0], 3))
    lb = np.empty((origin.shape[0], 3))
    sp = _speed_arrays(s_link.shape[0], origin.shape[0])
    q = np.empty(dof)
    dq = np.empty(dof)
    no_env = np.zeros((1, 1), dtype=np.bool_)
    no_self = np.zeros(1, dtype=np.bool_)
    for i in range(n):
        inside = True
        d = 0.0
        for j in range(dof):
            dq[j] = qb[i, j] - qa[i, j]
            d = max(d, abs(dq[j]))
            if qa[i, j] < lo[j] or qa[i, j] > hi[j] or qb[i, j] < lo[j] or qb[i, j] > hi[j]:
                inside = False
        if not inside:
            out[i] = -1.0
            continue
        _speeds(dq, reach, growth, kin, s_link, origin.shape[0], static_ends, sp)
        floor = min_step / d if d > 0.0 else 1.0
        s = s0[i]
        while True:
            for j in range(dof):
                q[j] = qa[i, j] + s * dq[j]
            ds = _certified_step(q, dq, sp, growth[0], kin, s_link, s_local, link_ball,
                                 prs, prs_start, scene, margin, tabs, frames, w, lb, 1.0 - s,
                                 0.0, no_env, no_self)  # fmt: skip
            if ds >= 1.0 - s:
                s = 1.0
                break
            if ds < floor:  # touching (ds < 0), or a graze closer than min_step certifies
                break
            s += ds
        out[i] = s
    return out


@nb.njit(cache=True)
def collision_flags_nb(q, kin, balls, scene, margin, bufs, tabs):
    """What the spheres say collides at ``q (dof,)``: ``env (L, O)`` link-obstacle pairs (pack
    order) with a sphere closer than its radius + ``margin``, ``self_hit (P,)`` overlapping
    sphere pairs, less those of link pairs a distance table certifies free; ``frames (L, 3,
    4)`` the link frames (all written in place). Grouped arguments: ``kin`` the chain
    (:meth:`PandaModel.kinematics`), ``balls = (s_link, s_local, pairs)``, ``scene = (cub,
    cyl, sph, bound)``, ``bufs = (frames, env, self_hit)``, ``tabs`` the distance tables
    (:attr:`PandaModel.table_arrays`)."""
    origin, parent, joint, kind, axis, scale, offset = kin
    s_link, s_local, prs = balls
    cub, cyl, sph, bound = scene
    frames, env, self_hit = bufs
    tab_id, tab_int, tab_float, tab_dist = tabs
    w = np.empty((s_link.shape[0], 3))
    _sphere_centres(q, origin, parent, joint, kind, axis, scale, offset, s_link, s_local, frames, w)
    env[:, :] = False
    n_obs = cub.shape[0] + cyl.shape[0] + sph.shape[0]
    for k in range(s_link.shape[0]):
        r = s_local[k, 3] + margin
        for o in range(n_obs):
            if not env[s_link[k], o]:
                ex, ey, ez = w[k, 0] - bound[o, 0], w[k, 1] - bound[o, 1], w[k, 2] - bound[o, 2]
                rb = r + bound[o, 3]
                if ex * ex + ey * ey + ez * ez > rb * rb:
                    continue  # beyond the obstacle's bounding ball
                if obstacle_sdf(o, cub, cyl, sph, w[k, 0], w[k, 1], w[k, 2]) < r:
                    env[s_link[k], o] = True
    verdict = np.full(tab_int.shape[0], -1)  # per table: -1 not asked, 0 unsure, 1 free
    for p in range(prs.shape[0]):
        a, b = prs[p, 0], prs[p, 1]
        dx, dy, dz = w[a, 0] - w[b, 0], w[a, 1] - w[b, 1], w[a, 2] - w[b, 2]
        rr = s_local[a, 3] + s_local[b, 3]
        hit = dx * dx + dy * dy + dz * dz < rr * rr
        if hit:
            t = tab_id[s_link[a], s_link[b]]
            if t >= 0:
                if verdict[t] < 0:
                    verdict[t] = _table_free(q, t, tab_int, tab_float, tab_dist)
                hit = verdict[t] == 0
        self_hit[p] = hit


@nb.njit(cache=True)
def _table_free(q, t, tab_int, tab_float, tab_dist):
    """1 when distance table ``t`` certifies its link pair free at ``q``, else 0.
    ``tab_int[t]``: joint 0, joint 1 (-1: none), cells along each, offset into ``tab_dist``;
    ``tab_float[t]``: lo 0, lo 1, step, reach 0, reach 1."""
    j0, j1, n0, n1, off = tab_int[t, 0], tab_int[t, 1], tab_int[t, 2], tab_int[t, 3], tab_int[t, 4]
    step = tab_float[t, 2]
    x0 = (q[j0] - tab_float[t, 0]) / step
    i0 = min(max(int(np.floor(x0 + 0.5)), 0), n0 - 1)
    moved = tab_float[t, 3] * abs(x0 - i0) * step
    i1 = 0
    if j1 >= 0:
        x1 = (q[j1] - tab_float[t, 1]) / step
        i1 = min(max(int(np.floor(x1 + 0.5)), 0), n1 - 1)
        moved += tab_float[t, 4] * abs(x1 - i1) * step
    return 1 if tab_dist[off + i0 * n1 + i1] > moved else 0


@nb.njit(cache=True)
def _tri_box(t, b, margin):
    """Triangle ``t (3, 3)`` (world) against packed cuboid ``b`` grown by ``margin`` on every
    side (separating axes: the box's 3, the triangle's normal, 9 edge products) -> overlap."""
    v = np.empty((3, 3))
    for i in range(3):
        dx, dy, dz = t[i, 0] - b[0], t[i, 1] - b[1], t[i, 2] - b[2]
        v[i, 0] = dx * b[3] + dy * b[6] + dz * b[9]
        v[i, 1] = dx * b[4] + dy * b[7] + dz * b[10]
        v[i, 2] = dx * b[5] + dy * b[8] + dz * b[11]
    h0, h1, h2 = b[12] + margin, b[13] + margin, b[14] + margin
    for a, h in ((0, h0), (1, h1), (2, h2)):
        lo = min(v[0, a], min(v[1, a], v[2, a]))
        hi = max(v[0, a], max(v[1, a], v[2, a]))
        if lo > h or hi < -h:
            return False
    e = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            e[i, j] = v[(i + 1) % 3, j] - v[i, j]
    nx = e[0, 1] * e[1, 2] - e[0, 2] * e[1, 1]
    ny = e[0, 2] * e[1, 0] - e[0, 0] * e[1, 2]
    nz = e[0, 0] * e[1, 1] - e[0, 1] * e[1, 0]
    d = nx * v[0, 0] + ny * v[0, 1] + nz * v[0, 2]
    if abs(d) > h0 * abs(nx) + h1 * abs(ny) + h2 * abs(nz):
        return False
    for i in range(3):
        ex, ey, ez = e[i, 0], e[i, 1], e[i, 2]
        for a in range(3):  # axis = e_i x unit_a
            if a == 0:
                ax, ay, az = 0.0, ez, -ey
            elif a == 1:
                ax, ay, az = -ez, 0.0, ex
            else:
                ax, ay, az = ey, -ex, 0.0
            p0 = ax * v[0, 0] + ay * v[0, 1] + az * v[0, 2]
            p1 = ax * v[1, 0] + ay * v[1, 1] + az * v[1, 2]
            p2 = ax * v[2, 0] + ay * v[2, 1] + az * v[2, 2]
            r = h0 * abs(ax) + h1 * abs(ay) + h2 * abs(az)
            if min(p0, min(p1, p2)) > r or max(p0, max(p1, p2)) < -r:
                return False
    return True


@nb.njit(cache=True)
def _tri_point_dist2(t, px, py, pz):
    """Squared distance from a point to triangle ``t (3, 3)`` (Ericson's closest point)."""
    ax, ay, az = t[0, 0], t[0, 1], t[0, 2]
    abx, aby, abz = t[1, 0] - ax, t[1, 1] - ay, t[1, 2] - az
    acx, acy, acz = t[2, 0] - ax, t[2, 1] - ay, t[2, 2] - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0 and d2 <= 0:
        cx, cy, cz = ax, ay, az
    else:
        bpx, bpy, bpz = px - t[1, 0], py - t[1, 1], pz - t[1, 2]
        d3 = abx * bpx + aby * bpy + abz * bpz
        d4 = acx * bpx + acy * bpy + acz * bpz
        cpx, cpy, cpz = px - t[2, 0], py - t[2, 1], pz - t[2, 2]
        d5 = abx * cpx + aby * cpy + abz * cpz
        d6 = acx * cpx + acy * cpy + acz * cpz
        vc = d1 * d4 - d3 * d2
        vb = d5 * d2 - d1 * d6
        va = d3 * d6 - d5 * d4
        if d3 >= 0 and d4 <= d3:
            cx, cy, cz = t[1, 0], t[1, 1], t[1, 2]
        elif d6 >= 0 and d5 <= d6:
            cx, cy, cz = t[2, 0], t[2, 1], t[2, 2]
        elif vc <= 0 and d1 >= 0 and d3 <= 0:
            w = d1 / (d1 - d3)
            cx, cy, cz = ax + w * abx, ay + w * aby, az + w * abz
        elif vb <= 0 and d2 >= 0 and d6 <= 0:
            w = d2 / (d2 - d6)
            cx, cy, cz = ax + w * acx, ay + w * acy, az + w * acz
        elif va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:
            w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            cx = t[1, 0] + w * (t[2, 0] - t[1, 0])
            cy = t[1, 1] + w * (t[2, 1] - t[1, 1])
            cz = t[1, 2] + w * (t[2, 2] - t[1, 2])
        else:
            den = 1.0 / (va + vb + vc)
            v_, w_ = vb * den, vc * den
            cx = ax + abx * v_ + acx * w_
            cy = ay + aby * v_ + acy * w_
            cz = az + abz * v_ + acz * w_
    dx, dy, dz = px - cx, py - cy, pz - cz
    return dx * dx + dy * dy + dz * dz


@nb.njit(cache=True)
def resolve_nb(q, kin, balls, scene, margin, self_collision, bufs, tabs, tri):
    """One configuration the spheres flag, settled as far as the kernel can: 0 free, 1
    colliding, 2 unsure: the pairs left in ``env`` (a cylinder) and ``self_hit`` (a link pair
    no table clears) go to FCL. Against boxes and balls the mesh triangles each flagged
    sphere holds (``tris[sph_tri[sph_tri_start[k]:sph_tri_start[k + 1]]]``, link frame) are
    tested exactly (separating axes; closest point), grown by ``margin``; self pairs use the
    distance tables. The joint limits are the caller's. Arguments grouped as in
    :func:`collision_flags_nb`; ``tri = (tris, sph_tri_start, sph_tri)``
    (:attr:`PandaModel.sphere_triangles`)."""
    collision_flags_nb(q, kin, balls, scene, margin, bufs, tabs)
    s_link, s_local, _ = balls
    cub, cyl, sph, bound = scene
    frames, env, self_hit = bufs
    tris, sph_tri_start, sph_tri = tri
    unsure = False
    n_cub, n_cyl = cub.shape[0], cyl.shape[0]
    world = np.empty((3, 3))
    for k in range(s_link.shape[0]):
        li = s_link[k]
        f = frames[li]
        x, y, z = s_local[k, 0], s_local[k, 1], s_local[k, 2]
        cx = f[0, 0] * x + f[0, 1] * y + f[0, 2] * z + f[0, 3]
        cy = f[1, 0] * x + f[1, 1] * y + f[1, 2] * z + f[1, 3]
        cz = f[2, 0] * x + f[2, 1] * y + f[2, 2] * z + f[2, 3]
        r = s_local[k, 3] + margin
        for o in range(env.shape[1]):
            if not env[li, o]:
                continue
            ex, ey, ez = cx - bound[o, 0], cy - bound[o, 1], cz - bound[o, 2]
            if ex * ex + ey * ey + ez * ez > (r + bound[o, 3]) ** 2:
                continue
            if obstacle_sdf(o, cub, cyl, sph, cx, cy, cz) >= r:
                continue
            # the sphere touches the obstacle: ask the mesh triangles it holds
            for m in range(sph_tri_start[k], sph_tri_start[k + 1]):
                tri = tris[sph_tri[m]]
                for i in range(3):
                    for j in range(3):
                        world[i, j] = (f[j, 0] * tri[i, 0] + f[j, 1] * tri[i, 1]
                                       + f[j, 2] * tri[i, 2] + f[j, 3])  # fmt: skip
                if o < n_cub:
                    if _tri_box(world, cub[o], margin):
                        return 1
                elif o < n_cub + n_cyl:
                    for i in range(3):  # a vertex inside: certain; else FCL decides
                        if obstacle_sdf(o, cub, cyl, sph, world[i, 0], world[i, 1],
                                        world[i, 2]) <= margin:  # fmt: skip
                            return 1
                else:
                    b = sph[o - n_cub - n_cyl]
                    rr = b[3] + margin
                    if _tri_point_dist2(world, b[0], b[1], b[2]) <= rr * rr:
                        return 1
            if n_cub <= o < n_cub + n_cyl:
                unsure = True  # a cylinder the vertices did not settle
            # boxes and balls: no triangle of the sphere touches it, so this pair is free
    for li in range(env.shape[0]):
        for o in range(env.shape[1]):
            if env[li, o] and not (n_cub <= o < n_cub + n_cyl):
                env[li, o] = False  # settled exactly above (a hit returned already)
    if self_collision:
        for p in range(self_hit.shape[0]):
            if self_hit[p]:
                unsure = True
                break
    return 2 if unsure else 0


@nb.njit(cache=True)
def resolve_many_nb(qs, kin, balls, scene, margin, self_collision, bufs, tabs, tri):
    """:func:`resolve_nb` for each row of ``qs (N, dof)`` -> codes ``(N,)`` (the buffers
    hold the last row's flags)."""
    out = np.empty(qs.shape[0], dtype=np.int64)
    for i in range(qs.shape[0]):
        out[i] = resolve_nb(qs[i], kin, balls, scene, margin, self_collision, bufs, tabs, tri)
    return out


@nb.njit(cache=True)
def motion_resolve_nb(
    qa, qb, res, first, kin, balls, link_ball, prs_start, scene, lo, hi, margin,
    self_collision, bufs, tabs, tri, q,
):  # fmt: skip
    """One straight motion ``qa -> qb (dof,)`` at ``res`` rad, coarse to fine, from the
    ``first``-th state of that order on: ``(0, -1)`` valid, ``(1, k)`` invalid at state k,
    ``(2, k)``: state k (left in ``q``, ``env``, ``self_hit``, ``frames``) needs the exact
    check; call again with ``first = k + 1`` when it is free."""
    origin, parent, joint, kind, axis, scale, offset = kin
    s_link, s_local, prs = balls
    cub, cyl, sph, bound = scene
    frames = bufs[0]
    dof = qa.shape[0]
    d = 0.0
    for j in range(dof):
        d = max(d, abs(qb[j] - qa[j]))
    steps = max(1, int(np.ceil(d / res)))
    order = _coarse_to_fine(steps)
    w = np.empty((s_link.shape[0], 3))
    lb = np.empty((origin.shape[0], 3))
    n_prs = prs_start[-1] if self_collision else 0
    start = prs_start if self_collision else prs_start[:1] * 0
    for idx in range(first, order.shape[0]):
        t = order[idx] / steps
        for j in range(dof):
            q[j] = (1.0 - t) * qa[j] + t * qb[j]
            if q[j] < lo[j] or q[j] > hi[j]:
                return 1, idx
        if _valid_one(q, origin, parent, joint, kind, axis, scale, offset, s_link, s_local,
                      link_ball, prs[:n_prs], start, cub, cyl, sph, bound, lo, hi, margin,
                      frames, w, lb):  # fmt: skip
            continue
        code = resolve_nb(q, kin, balls, scene, margin, self_collision, bufs, tabs, tri)
        if code == 1:
            return 1, idx
        if code == 2:
            return 2, idx
    return 0, -1


SPHERE_SOURCES = ("fitted", "urdf")


def sphere_set(
    which: str = DEFAULT_DESCRIPTION, source: str = "fitted"
) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """The collision spheres of a Panda description: ``(link (S,), xyzr (S, 4), self pairs
    (P, 2), where they come from)``. ``legacy``: cdmp's spheres fitted to pybullet's hulls,
    with their calibrated pairs. ``moveit``: ``source="fitted"``, cdmp's fitter run on its
    collision meshes (each hull covered: conservative); ``"urdf"``: the 59 spheres of the
    spherized URDF that VAMP ships (tight, not conservative); self pairs: every sphere pair
    of the link pairs the SRDF leaves checked. Another arm (:class:`cdmp.robots.description.
    ArmFiles`): :func:`cdmp.robots.description.sphere_set`."""
    if not isinstance(which, str):
        from cdmp.robots.description import sphere_set as arm_spheres

        return arm_spheres(which)
    if which == "legacy":
        link, xyzr = spheres()
        return link, xyzr, pairs(), "fitted to pybullet's Panda hulls (panda-spheres.json)"
    if source not in SPHERE_SOURCES:
        raise ValueError(f"sphere source must be one of {SPHERE_SOURCES}, got {source!r}")
    d = description(which)
    if source == "urdf":
        f = asset_dir() / "panda_spherized.urdf"
        link, xyzr = spheres_from_urdf(d, f)
        src = f"{f.name} (VAMP)"
    else:
        import json

        f = asset_dir() / "spheres-fitted.json"
        data = json.loads(f.read_text())
        link = np.array([li for li, n in enumerate(d.links) for _ in data["links"].get(n, [])])
        xyzr = np.array([s for n in d.links for s in data["links"].get(n, [])], dtype=np.float64)
        src = f"{f.name} (cdmp's fitter)"
    from cdmp.robots.description import sphere_pairs

    return link, xyzr, sphere_pairs(link, d.self_pairs), src


class PandaModel:
    """The sphere model's constant arrays (shared by every checker): a description's chain
    (:mod:`cdmp.robots.urdf`), its spheres and self-collision sphere pairs."""

    def __init__(self, which=DEFAULT_DESCRIPTION, spheres: str = "fitted"):
        """``which``: a Panda description's name, or another arm's files
        (:class:`cdmp.robots.description.ArmFiles`)."""
        self.which = which
        self.description = description(which)
        self.chain = ch = chain(which)
        (self.origin, self.parent, self.joint, self.kind, self.axis, self.scale,
         self.offset) = ch.arrays()  # fmt: skip
        self.sphere_kind = "fitted" if which == "legacy" else spheres
        link, xyzr, prs, self.sphere_source = sphere_set(which, spheres)
        self.s_link = link.astype(np.int64)
        self.s_local = np.ascontiguousarray(xyzr)
        # self-collision sphere pairs grouped by link pair: pairs[start[g]:start[g + 1]]
        key = self.s_link[prs[:, 0]] * 1000 + self.s_link[prs[:, 1]]
        order = np.argsort(key, kind="stable")
        self.pairs = np.ascontiguousarray(prs[order])
        _, first = np.unique(key[order], return_index=True)
        self.pairs_start = np.append(first, len(prs)).astype(np.int64)
        # per link, a ball holding all its spheres (link frame): x, y, z, r
        self.link_ball = np.zeros((len(self.origin), 4))
        for li in range(len(self.origin)):
            s = self.s_local[self.s_link == li]
            if len(s):
                c = s[:, :3].mean(0)
                self.link_ball[li] = [*c, (np.linalg.norm(s[:, :3] - c, axis=1) + s[:, 3]).max()]
        self.lower = self.description.lower.copy()
        self.upper = self.description.upper.copy()
        self.dof = self.description.dof

    @functools.cached_property
    def torch_spheres(self) -> SphereModel:
        """This model's differentiable spheres (:class:`SphereModel`, float32), made once."""
        return SphereModel(self).float()

    @functools.cached_property
    def pair_tables(self) -> dict:
        """``{(a, b): PairTable}``: distance certificates for the self pairs that two joints
        move against each other (:func:`cdmp.robots.meshes.pair_tables`), shipped for the
        MoveIt description (``pair-tables.npz``, checked against its fingerprint)."""
        if not isinstance(self.which, str):  # another arm: made for it once, cached
            from cdmp.robots.description import pair_tables

            return pair_tables(self)
        if self.which != "moveit":
            return {}
        from cdmp.robots.meshes import load_pair_tables

        f = asset_dir() / "pair-tables.npz"
        return load_pair_tables(f, self.description.fingerprint()) if f.exists() else {}

    @functools.cached_property
    def sphere_triangles(self) -> tuple:
        """The mesh triangles each sphere may hold, for the kernel's exact tests: ``(tris
        (T, 3, 3) link frames, start (S + 1,), index (M,))``: triangle ``t`` of link ``l``
        is listed under every sphere of ``l`` that meets the triangle's bounding ball (the
        spheres cover the surface, so a triangle's part inside an obstacle lies in a listed
        sphere that touches the obstacle)."""
        from cdmp.robots.meshes import geometry_triangles

        tris, owner = [], []
        for li, geoms in enumerate(self.description.geometry):
            for g in geoms:  # a primitive as a polyhedron that holds it
                v, f = geometry_triangles(g)
                v = v @ g.origin[:3, :3].T + g.origin[:3, 3]
                tris.append(v[f])
                owner.append(np.full(len(f), li))
        if not tris:
            return (
                np.zeros((0, 3, 3)),
                np.zeros(len(self.s_link) + 1, np.int64),
                np.zeros(0, np.int64),
            )
        tris_a, owner_a = np.concatenate(tris), np.concatenate(owner)
        centre = tris_a.mean(1)
        radius = np.linalg.norm(tris_a - centre[:, None], axis=2).max(1)
        lists = []
        for k in range(len(self.s_link)):
            mine = np.nonzero(owner_a == self.s_link[k])[0]
            d = np.linalg.norm(centre[mine] - self.s_local[k, :3], axis=1)
            lists.append(mine[d <= radius[mine] + self.s_local[k, 3]])
        start = np.concatenate([[0], np.cumsum([len(x) for x in lists])]).astype(np.int64)
        index = np.concatenate(lists).astype(np.int64) if lists else np.zeros(0, np.int64)
        return np.ascontiguousarray(tris_a), start, index

    @functools.cached_property
    def table_arrays(self) -> tuple:
        """:attr:`pair_tables` packed for the kernels: ``(tab_id (L, L), tab_int (T, 5),
        tab_float (T, 5), tab_dist (N,))``."""
        L = len(self.origin)
        tab_id = np.full((L, L), -1, dtype=np.int64)
        ints, floats, dists = [], [], []
        off = 0
        for t, ((a, b), tb) in enumerate(self.pair_tables.items()):
            tab_id[a, b] = tab_id[b, a] = t
            d = np.asarray(tb.dist, dtype=np.float64).reshape(tb.dist.shape[0], -1)
            j1 = tb.joints[1] if len(tb.joints) > 1 else -1
            ints.append([tb.joints[0], j1, d.shape[0], d.shape[1], off])
            lo1 = tb.lo[1] if len(tb.joints) > 1 else 0.0
            r1 = tb.reach[1] if len(tb.joints) > 1 else 0.0
            floats.append([tb.lo[0], lo1, tb.step, tb.reach[0], r1])
            dists.append(d.ravel())
            off += d.size
        return (
            tab_id,
            np.array(ints, dtype=np.int64).reshape(-1, 5),
            np.array(floats, dtype=np.float64).reshape(-1, 5),
            np.concatenate(dists) if dists else np.zeros(1),
        )

    @functools.cached_property
    def reach(self) -> np.ndarray:
        """``(S, dof)``: how far sphere ``k``'s centre can move per unit of joint ``j`` in any
        configuration: a revolute joint turns it about an axis through its link's origin, at
        most as far from it as the chain's offsets from that link to the sphere's add up to
        (|scale| × that, per radian); a prismatic joint moves it |scale| per metre. Along a
        straight motion ``dq`` a centre moves at most ``reach[k] @ |dq|``."""
        return self._reach(0.0)

    @functools.cached_property
    def link_reach(self) -> np.ndarray:
        """``(L, dof)``: :attr:`reach` for every point of a link's spheres (so of its meshes,
        which they cover): the largest over the link's spheres of their centre's bound with
        the radius added."""
        per = self._reach(1.0)
        out = np.zeros((len(self.origin), self.dof))
        for li in range(len(self.origin)):
            mine = per[self.s_link == li]
            if len(mine):
                out[li] = mine.max(0)
        return out

    @functools.cached_property
    def max_extent(self) -> float:
        """m: no sphere reaches farther than this from the world origin in any configuration
        (each sphere's offset and radius plus every frame offset up its chain, and a
        prismatic joint's longest travel: the triangle inequality)."""
        return float(self._walk(1.0)[1].max())

    def _reach(self, radius: float) -> np.ndarray:
        return self._walk(radius)[0]

    @functools.cached_property
    def chain_reach(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What a speed bound taken at the current state needs (conservative advancement,
        :mod:`cdmp.robots.panda.speeds`): ``(chain (S, C), below (S, C,
        dof), below_r (S, C, dof))``, :meth:`_walk`'s of the centres and of every point of
        the spheres."""
        _, _, chain, below = self._walk(0.0)
        return chain, below, self._walk(1.0)[3]

    def _walk(self, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Up each sphere's chain, for its centre plus ``radius`` times its radius: its
        :attr:`reach` ``(S, dof)``; how far ``(S,)`` it can be from the world origin; the
        nodes of its chain that a joint moves, ``chain (S, C)`` (from its own link up; -1
        past the last); and ``below (S, C, dof)``, how fast per unit of each joint the
        point can move relative to that node's frame, from the joints below the node alone.
        A revolute joint moves it at most |scale| times the farthest it can be from that
        joint's origin (the offsets up to it and the prismatic travel below it: the
        triangle inequality), a prismatic one |scale|. A node's own joint and those above
        it move the point and the node's axis together, so the point's distance from that
        axis changes only at the ``below`` rate; ``reach`` sums every joint of the chain."""
        n_s, n_l = len(self.s_link), len(self.origin)
        out = np.zeros((n_s, self.dof))
        extent = np.zeros(n_s)
        chain = np.full((n_s, n_l), -1, dtype=np.int64)
        below = np.zeros((n_s, n_l, self.dof))
        for k, li in enumerate(self.s_link):
            dist = float(np.linalg.norm(self.s_local[k, :3])) + radius * self.s_local[k, 3]
            travel = 0.0
            node, c = int(li), 0
            while node >= 0:
                j = int(self.joint[node])
                if j >= 0:
                    chain[k, c], below[k, c] = node, out[k]
                    c += 1
                    if self.kind[node] == 3:
                        out[k, j] += abs(float(self.scale[node]))
                        lim = max(abs(self.lower[j]), abs(self.upper[j]))
                        travel += abs(float(self.scale[node])) * lim + abs(float(self.offset[node]))
                    else:
                        out[k, j] += abs(float(self.scale[node])) * (dist + travel)
                dist += float(np.linalg.norm(self.origin[node][:3, 3]))
                node = int(self.parent[node])
            extent[k] = dist + travel
        width = max(1, int((chain >= 0).sum(axis=1).max(initial=0)))
        return (out, extent, np.ascontiguousarray(chain[:, :width]),
                np.ascontiguousarray(below[:, :width]))  # fmt: skip

    @functools.cached_property
    def no_tables(self) -> tuple:
        """:attr:`table_arrays` with no table (the spheres alone decide)."""
        L = len(self.origin)
        return (np.full((L, L), -1, dtype=np.int64), np.zeros((0, 5), np.int64),
                np.zeros((0, 5)), np.zeros(1))  # fmt: skip

    def kinematics(self) -> tuple:
        """The chain arrays the numba kernels take."""
        return (self.origin, self.parent, self.joint, self.kind, self.axis, self.scale,
                self.offset)  # fmt: skip

    def fingerprint(self) -> str:
        """A short hash of the whole collision model: kinematics, limits, spheres, pairs."""
        import hashlib

        h = hashlib.sha256(self.description.fingerprint().encode())
        h.update(np.round(self.s_local, 9).tobytes())
        h.update(self.s_link.tobytes())
        h.update(np.sort(self.pairs, axis=1).tobytes())
        return h.hexdigest()[:16]

    def centres_np(self, q: np.ndarray) -> np.ndarray:
        """Reference: world sphere centres ``(N, S, 3)`` for ``q (N, 7)``."""
        f = fk_numpy(q, self.chain)[:, self.s_link]
        return np.einsum("nsij,sj->nsi", f[:, :, :3, :3], self.s_local[:, :3]) + f[:, :, :3, 3]

    def states_valid_np(self, scene: Scene3D, q: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Reference validity of ``q (N, 7)`` -> ``(N,)`` (slow, clear)."""
        q = np.asarray(q, dtype=np.float64).reshape(-1, self.dof)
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
        self.fk = TorchFK(m.chain)
        self.register_buffer("s_local", torch.as_tensor(m.s_local))
        self.register_buffer("s_link", torch.as_tensor(m.s_link), persistent=False)
        self.register_buffer("pairs", torch.as_tensor(m.pairs), persistent=False)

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
