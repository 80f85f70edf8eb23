"""Refinement's collision cost of an arm, and its gradient, in one numba kernel; and
refinement's whole loop for an arm in another (:func:`arm_refine_steps_nb`).

The torch form (:func:`cdmp.cascade.refine._panda_cost`: differentiable kinematics, the
field sampled by ``grid_sample``, autograd) spends most of a refinement step on small
tensor operations and their backward pass. Here each configuration's link frames, sphere
centres, field values and gradients are computed in one loop, and the gradient reaches the
joints through the kinematic chain directly (a revolute joint moves a point ``p`` at
``axis x (p - origin)`` per radian). The same quantities as the torch form, checked against
it in ``tests/cascade/test_refine_nb.py``.
"""

from __future__ import annotations

import numba as nb
import numpy as np
import torch

from cdmp.learned.cloud_kernels import _FAR, _envelope
from cdmp.robots.panda.kinematics import joint_axis_nb, link_frames_nb


@nb.njit(cache=True)
def _field_at(values, lo, h, p, grad, idx, t, live):
    """Trilinear value of ``values (nx, ny, nz)`` (grid points ``lo + index * h``) at
    ``p (3,)``, clamped to the grid's border like ``grid_sample(padding_mode="border",
    align_corners=True)``; its gradient written to ``grad (3,)`` (0 along an axis where
    ``p`` lies beyond the border). ``idx`` (int), ``t``, ``live``: scratch arrays (3,)."""
    for a in range(3):
        n = values.shape[a]
        x = (p[a] - lo[a]) / h
        live[a] = 1.0
        if x <= 0.0:
            x = 0.0
            live[a] = 0.0
        elif x >= n - 1:
            x = n - 1.0
            live[a] = 0.0
        i = min(int(np.floor(x)), n - 2)
        idx[a] = i
        t[a] = x - i
    i, j, k = idx[0], idx[1], idx[2]
    tx, ty, tz = t[0], t[1], t[2]
    c000, c100 = values[i, j, k], values[i + 1, j, k]
    c010, c110 = values[i, j + 1, k], values[i + 1, j + 1, k]
    c001, c101 = values[i, j, k + 1], values[i + 1, j, k + 1]
    c011, c111 = values[i, j + 1, k + 1], values[i + 1, j + 1, k + 1]
    c00 = c000 + tx * (c100 - c000)
    c10 = c010 + tx * (c110 - c010)
    c01 = c001 + tx * (c101 - c001)
    c11 = c011 + tx * (c111 - c011)
    c0 = c00 + ty * (c10 - c00)
    c1 = c01 + ty * (c11 - c01)
    # d/dx, d/dy, d/dz of the trilinear form, per grid unit, then per metre
    dx0 = (c100 - c000) + ty * ((c110 - c010) - (c100 - c000))
    dx1 = (c101 - c001) + ty * ((c111 - c011) - (c101 - c001))
    grad[0] = live[0] * (dx0 + tz * (dx1 - dx0)) / h
    grad[1] = live[1] * ((c10 - c00) + tz * ((c11 - c01) - (c10 - c00))) / h
    grad[2] = live[2] * (c1 - c0) / h
    return c0 + tz * (c1 - c0)


@nb.njit(cache=True)
def arm_cost_nb(
    q, origin, parent, joint, kind, axis, scale, offset, s_link, s_local, below, values, lo, h,
    margin, pa, pb, gap_kept, cost, grad, clear,
):  # fmt: skip
    """:func:`_arm_cost_range_nb` over every configuration, in one thread (the reference of
    :func:`arm_cost_parallel_nb`)."""
    _arm_cost_range_nb(q, origin, parent, joint, kind, axis, scale, offset, s_link, s_local,
                       below, values, lo, h, margin, pa, pb, gap_kept, cost, grad, clear, 0,
                       q.shape[0])  # fmt: skip


@nb.njit(cache=True, parallel=True)
def arm_cost_parallel_nb(
    q, origin, parent, joint, kind, axis, scale, offset, s_link, s_local, below, values, lo, h,
    margin, pa, pb, gap_kept, cost, grad, clear, parts,
):  # fmt: skip
    """:func:`arm_cost_nb`, the configurations split into ``parts`` contiguous shares, one
    per thread of numba's (each configuration's figures are computed as in one thread, so
    the result is the same to the bit)."""
    n = q.shape[0]
    for c in nb.prange(parts):
        _arm_cost_range_nb(q, origin, parent, joint, kind, axis, scale, offset, s_link,
                           s_local, below, values, lo, h, margin, pa, pb, gap_kept, cost, grad,
                           clear, c * n // parts, (c + 1) * n // parts)  # fmt: skip


MIN_PER_THREAD = 32  # configurations a thread is given at least (fewer: not worth a thread)


def thread_parts(n: int) -> int:
    """How many of numba's threads share ``n`` configurations (at least 1)."""
    return max(1, min(nb.get_num_threads(), n // MIN_PER_THREAD))


@nb.njit(cache=True)
def _arm_cost_range_nb(
    q, origin, parent, joint, kind, axis, scale, offset, s_link, s_local, below, values, lo, h,
    margin, pa, pb, gap_kept, cost, grad, clear, first, stop,
):  # fmt: skip
    """For each configuration ``q[first:stop]`` of ``q (N, dof)``: ``cost[n]`` = sum over spheres of
    ``relu(margin - clearance)^2`` (clearance: the field at the centre less the radius) plus,
    over the watched self pairs ``(pa[k], pb[k])``, ``relu(gap_kept - gap)^2``; ``grad
    (N, dof)`` its gradient; ``clear (N, S)`` each sphere's clearance. The chain's arrays as
    :meth:`cdmp.robots.panda.kinematics.Chain.arrays`; ``s_link (S,)``, ``s_local (S, 4)``
    (x, y, z, r in the link's frame); ``below (S, L)``: whether link ``l`` moves sphere ``s``
    (its own link or one before it in the chain)."""
    n_links = origin.shape[0]
    n_s = s_link.shape[0]
    frames = np.empty((n_links, 3, 4))
    w = np.empty((n_s, 3))
    gw = np.empty((n_s, 3))
    g3 = np.empty(3)
    idx, t, live = np.empty(3, np.int64), np.empty(3), np.empty(3)
    for n in range(first, stop):
        link_frames_nb(q[n], origin, parent, joint, kind, axis, scale, offset, frames)
        c = 0.0
        for s in range(n_s):
            f = frames[s_link[s]]
            for i in range(3):
                w[s, i] = (f[i, 0] * s_local[s, 0] + f[i, 1] * s_local[s, 1]
                           + f[i, 2] * s_local[s, 2] + f[i, 3])  # fmt: skip
            cl = _field_at(values, lo, h, w[s], g3, idx, t, live) - s_local[s, 3]
            clear[n, s] = cl
            e = margin - cl
            if e > 0.0:
                c += e * e
                for i in range(3):
                    gw[s, i] = -2.0 * e * g3[i]
            else:
                for i in range(3):
                    gw[s, i] = 0.0
        for k in range(pa.shape[0]):
            a, b = pa[k], pb[k]
            d0, d1, d2 = w[a, 0] - w[b, 0], w[a, 1] - w[b, 1], w[a, 2] - w[b, 2]
            dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            e = gap_kept - (dist - s_local[a, 3] - s_local[b, 3])
            if e > 0.0 and dist > 1e-12:
                c += e * e
                m = -2.0 * e / dist
                gw[a, 0] += m * d0
                gw[a, 1] += m * d1
                gw[a, 2] += m * d2
                gw[b, 0] -= m * d0
                gw[b, 1] -= m * d1
                gw[b, 2] -= m * d2
        cost[n] = c
        for j in range(grad.shape[1]):
            grad[n, j] = 0.0
        for li in range(n_links):
            jn = joint[li]
            if jn < 0:
                continue
            f = frames[li]
            ax, ay, az = joint_axis_nb(f, kind[li], axis[li])
            acc = 0.0
            for s in range(n_s):
                if not below[s, li]:
                    continue
                if kind[li] == 3:  # prismatic: every point moves along the axis
                    acc += gw[s, 0] * ax + gw[s, 1] * ay + gw[s, 2] * az
                    continue
                rx, ry, rz = w[s, 0] - f[0, 3], w[s, 1] - f[1, 3], w[s, 2] - f[2, 3]
                acc += (gw[s, 0] * (ay * rz - az * ry) + gw[s, 1] * (az * rx - ax * rz)
                        + gw[s, 2] * (ax * ry - ay * rx))  # fmt: skip
            grad[n, jn] += scale[li] * acc


class ArmCost:
    """Refinement's collision cost of an arm's states against a distance field, the same as
    :func:`cdmp.cascade.refine._panda_cost`'s: called on ``q (B, P, dof)`` (a tensor that may
    require gradients) -> ``(cost (B,), clearance (B, P, S))``."""

    def __init__(self, field, robot, margin: float, pairs: np.ndarray, parallel: bool = True):
        self.parallel = parallel  # numba's threads share the configurations out (same result)
        m = robot.model
        self.chain = m.chain.arrays()
        parent = self.chain[1]
        n_links = len(parent)
        moves = np.zeros((n_links, n_links), bool)  # moves[l, k]: link k moves link l
        for li in range(n_links):
            k = li
            while k >= 0:
                moves[li, k] = True
                k = parent[k]
        self.s_local = np.ascontiguousarray(m.s_local, dtype=np.float64)
        self.s_link = np.ascontiguousarray(m.s_link, dtype=np.int64)
        self.below = np.ascontiguousarray(moves[self.s_link])
        self.values = np.ascontiguousarray(field.values.numpy(), dtype=np.float64)
        if self.values.ndim != 3:
            raise ValueError(f"an arm's distance field is 3-D, got {self.values.ndim}-D")
        self.lo = np.asarray(field.lo, dtype=np.float64)
        self.h = float(field.h)
        self.margin = float(margin)
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        self.pa, self.pb = np.ascontiguousarray(pairs[:, 0]), np.ascontiguousarray(pairs[:, 1])

    def numpy(self, q: np.ndarray, gap_kept: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``q (N, dof)`` -> ``(cost (N,), gradient (N, dof), clearance (N, S))``."""
        q = np.ascontiguousarray(q, dtype=np.float64)
        cost = np.empty(len(q))
        grad = np.empty_like(q)
        clear = np.empty((len(q), len(self.s_link)))
        args = (q, *self.chain, self.s_link, self.s_local, self.below, self.values, self.lo,
                self.h, self.margin, self.pa, self.pb, gap_kept, cost, grad, clear)  # fmt: skip
        parts = thread_parts(len(q)) if self.parallel else 1
        if parts > 1:
            arm_cost_parallel_nb(*args, parts)
        else:
            arm_cost_nb(*args)
        return cost, grad, clear

    def __call__(self, q: torch.Tensor, gap_kept: float) -> tuple[torch.Tensor, torch.Tensor]:
        return _ArmCostFn.apply(q, self, gap_kept)


class _ArmCostFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, q: torch.Tensor, cost: ArmCost, gap_kept: float):
        b, p, d = q.shape
        c, g, cl = cost.numpy(q.detach().reshape(-1, d).numpy(), gap_kept)
        ctx.save_for_backward(torch.as_tensor(g.reshape(b, p, d), dtype=q.dtype))
        clear = torch.as_tensor(cl.reshape(b, p, -1), dtype=q.dtype)
        ctx.mark_non_differentiable(clear)
        return torch.as_tensor(c.reshape(b, p).sum(1), dtype=q.dtype), clear

    @staticmethod
    def backward(ctx, g_cost, g_clear):
        (grad,) = ctx.saved_tensors
        return g_cost[:, None, None] * grad, None, None


# ---- the distance field of a point cloud (DistanceField.from_points), in numba ----

INF = _FAR  # no occupied cell (the shared envelope's value for none on a line yet)


@nb.njit(cache=True, inline="always")
def _carry_line(d2, site, base, step, m, f, d, v, z, arg, carry):
    """One pass of the separable transform along one line of the flat grids ``d2`` (squared
    distances so far) and ``site`` (the flat index of the nearest occupied cell so far):
    ``m`` cells ``step`` apart from ``base``; the rest scratch of ``m`` (``z``: ``m + 1``)."""
    for q in range(m):
        f[q] = d2[base + q * step]
        carry[q] = site[base + q * step]
    _envelope(f, m, d, v, z, arg)
    for q in range(m):
        d2[base + q * step] = d[q]
        site[base + q * step] = carry[arg[q]]


@nb.njit(cache=True)
def _nearest_flat(occupied):
    """:func:`nearest_cell_nb` on the flat grid: ``(squared distance (nx * ny * nz,), flat
    index of the nearest occupied cell (nx * ny * nz,))``, INF and -1 where none is."""
    nx, ny, nz = occupied.shape
    cells = nx * ny * nz
    d2 = np.full(cells, INF)
    site = np.full(cells, -1, np.int64)
    flat = occupied.ravel()
    if not flat.any():
        return d2, site
    for c in range(cells):
        if flat[c]:
            d2[c] = 0.0
            site[c] = c
    m = max(nx, ny, nz)
    f, d, z = np.empty(m), np.empty(m), np.empty(m + 1)
    v, arg, carry = np.empty(m, np.int64), np.empty(m, np.int64), np.empty(m, np.int64)
    # Felzenszwalb and Huttenlocher's lower envelope of parabolas, one axis at a time (the
    # cloud check's, cdmp.learned.cloud_kernels._envelope), each pass carrying the nearest
    # site of the passes before; a line with no site yet has values of INF or more and
    # sites that a later pass never picks
    for i in range(nx):  # along z (contiguous)
        for j in range(ny):
            _carry_line(d2, site, (i * ny + j) * nz, 1, nz, f, d, v, z, arg, carry)
    for i in range(nx):  # along y
        for k in range(nz):
            _carry_line(d2, site, i * ny * nz + k, nz, ny, f, d, v, z, arg, carry)
    for j in range(ny):  # along x
        for k in range(nz):
            _carry_line(d2, site, j * nz + k, ny * nz, nx, f, d, v, z, arg, carry)
    return d2, site


@nb.njit(cache=True)
def nearest_cell_nb(occupied):
    """For each cell of the grid ``occupied (nx, ny, nz)`` (bool): the squared distance (in
    cells) to the nearest occupied cell's centre ``(nx, ny, nz)`` and that cell's index
    ``(3, nx, ny, nz)`` (all INF and -1 where nothing is occupied), by three separable
    passes, as ``scipy.ndimage.distance_transform_edt(~occupied, return_indices=True)``
    (ties may go to another cell at the same distance)."""
    nx, ny, nz = occupied.shape
    d2, site = _nearest_flat(occupied)
    idx = np.empty((3, nx * ny * nz), np.int64)
    for c in range(nx * ny * nz):
        s = site[c]
        if s < 0:
            idx[0, c] = idx[1, c] = idx[2, c] = -1
        else:
            idx[0, c] = s // (ny * nz)
            idx[1, c] = (s // nz) % ny
            idx[2, c] = s % nz
    return d2.reshape((nx, ny, nz)), idx.reshape((3, nx, ny, nz))


@nb.njit(cache=True)
def enclosed_nb(core):
    """The cells of ``core (nx, ny, nz)`` (bool) that no path of face-adjacent core cells
    joins to the grid's border, as ``scipy.ndimage.binary_fill_holes(~core) & core``."""
    nx, ny, nz = core.shape
    reached = np.zeros(core.shape, np.bool_)
    stack = np.empty((core.size, 3), np.int64)
    top = 0
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                on_border = i == 0 or j == 0 or k == 0 or i == nx - 1 or j == ny - 1 or k == nz - 1
                if on_border and core[i, j, k] and not reached[i, j, k]:
                    reached[i, j, k] = True
                    stack[top, 0], stack[top, 1], stack[top, 2] = i, j, k
                    top += 1
    while top > 0:
        top -= 1
        i, j, k = stack[top, 0], stack[top, 1], stack[top, 2]
        for a in range(6):
            u, w, y = i, j, k
            if a == 0:
                u -= 1
            elif a == 1:
                u += 1
            elif a == 2:
                w -= 1
            elif a == 3:
                w += 1
            elif a == 4:
                y -= 1
            else:
                y += 1
            if u < 0 or w < 0 or y < 0 or u >= nx or w >= ny or y >= nz:
                continue
            if core[u, w, y] and not reached[u, w, y]:
                reached[u, w, y] = True
                stack[top, 0], stack[top, 1], stack[top, 2] = u, w, y
                top += 1
    return core & ~reached


@nb.njit(cache=True)
def point_field_nb(pts, lo, h, n, signed, shell):
    """:meth:`cdmp.cascade.refine.DistanceField.from_points`'s values ``(n[0], n[1], n[2])``
    (float32) for points ``pts (N, 3)`` on the grid ``lo + index * h``: each grid point's
    distance to a point of its nearest occupied cell (the last of that cell's points), and
    with ``signed`` negative at the cells at least ``shell`` cells from every occupied cell
    that the border cannot reach through such cells."""
    nx, ny, nz = n[0], n[1], n[2]
    rep = np.full((nx, ny, nz), -1, np.int64)
    c = np.empty(3, np.int64)
    for p in range(pts.shape[0]):
        for a in range(3):
            c[a] = min(max(int(np.rint((pts[p, a] - lo[a]) / h)), 0), n[a] - 1)
        rep[c[0], c[1], c[2]] = p
    d2, site = _nearest_flat(rep >= 0)
    reps = rep.ravel()
    out = np.empty((nx, ny, nz), np.float32)
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                s = site[(i * ny + j) * nz + k]
                if s < 0:
                    out[i, j, k] = 1e3
                    continue
                p = reps[s]
                # as the reference: the grid in float32 steps, the point in float32
                x0 = (lo[0] + np.float32(h * np.float32(i))) - np.float64(np.float32(pts[p, 0]))
                x1 = (lo[1] + np.float32(h * np.float32(j))) - np.float64(np.float32(pts[p, 1]))
                x2 = (lo[2] + np.float32(h * np.float32(k))) - np.float64(np.float32(pts[p, 2]))
                out[i, j, k] = np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    if signed:
        inside = enclosed_nb(d2.reshape((nx, ny, nz)) >= shell * shell)
        for i in range(nx):
            for j in range(ny):
                for k in range(nz):
                    if inside[i, j, k]:
                        out[i, j, k] = -out[i, j, k]
    return out


# ---- refinement's steps for an arm, in one kernel (cdmp.cascade.refine.refine's loop) ----


@nb.njit(cache=True, parallel=True)
def arm_refine_steps_nb(
    x, n_steps, done_before, m1, m2, lr, inv_scale, lower, upper, w_collision, w_smooth,
    w_length, between, reach, guard_free, out_by, origin, parent, joint, kind, axis, scale,
    offset, s_link, s_local, below, values, lo, h, margin, pa, pb, gap_kept, parts,
):  # fmt: skip
    """``n_steps`` of :func:`cdmp.cascade.refine.refine`'s loop on plans ``x (B, H, D)``
    (float64, their inner states changed in place): the collision hinge of the states and
    of ``between`` points inside each motion (:func:`_arm_cost_range_nb`, the points shared
    out over ``parts`` threads), smoothness and length in units of ``1 / inv_scale (D,)``,
    Adam's step (``m1, m2 (B, H, D)``: its moments, ``done_before`` steps taken so far;
    torch's defaults: betas 0.9 and 0.999, eps 1e-8), the projection onto ``[lower, upper]``
    and the tunnelling guard (:func:`cdmp.cascade.refine._tunnel_guard`; ``out_by`` < 0:
    none). The same arithmetic as the torch loop, in float64."""
    b, hz, d = x.shape
    n_p = hz + (hz - 1) * between
    n_s = s_link.shape[0]
    pts = np.empty((b * n_p, d))
    cost = np.empty(b * n_p)
    grad = np.empty((b * n_p, d))
    clear = np.empty((b * n_p, n_s))
    g = np.empty((hz, d))
    v = np.empty((hz - 1, d))
    acc = np.empty((max(hz - 2, 0), d))
    gv = np.empty((hz - 1, d))
    step = np.empty((hz, d))
    n_all = b * n_p
    for it in range(n_steps):
        k = done_before + it + 1  # Adam's step count
        c1 = 1.0 - 0.9**k
        c2 = np.sqrt(1.0 - 0.999**k)
        for bi in range(b):  # the points: the states, then ``between`` inside each motion
            base = bi * n_p
            for i in range(hz):
                for j in range(d):
                    pts[base + i, j] = x[bi, i, j]
            for i in range(hz - 1):
                for e in range(between):
                    t = (e + 1.0) / (between + 1.0)
                    r = base + hz + i * between + e
                    for j in range(d):
                        pts[r, j] = x[bi, i, j] + t * (x[bi, i + 1, j] - x[bi, i, j])
        for c in nb.prange(parts):
            first, stop = c * n_all // parts, (c + 1) * n_all // parts
            _arm_cost_range_nb(pts, origin, parent, joint, kind, axis, scale, offset, s_link,
                               s_local, below, values, lo, h, margin, pa, pb, gap_kept, cost,
                               grad, clear, first, stop)  # fmt: skip
        for bi in range(b):
            base = bi * n_p
            for i in range(hz):
                for j in range(d):
                    g[i, j] = w_collision * grad[base + i, j]
            for i in range(hz - 1):
                for e in range(between):
                    t = (e + 1.0) / (between + 1.0)
                    r = base + hz + i * between + e
                    for j in range(d):
                        g[i, j] += w_collision * (1.0 - t) * grad[r, j]
                        g[i + 1, j] += w_collision * t * grad[r, j]
            # smoothness: w_smooth * H * sum |v[i+1] - v[i]|^2, length: w_length * sum |v|^2,
            # v[i] = (x[i+1] - x[i]) / scale
            for i in range(hz - 1):
                for j in range(d):
                    v[i, j] = (x[bi, i + 1, j] - x[bi, i, j]) * inv_scale[j]
            for i in range(hz - 2):
                for j in range(d):
                    acc[i, j] = v[i + 1, j] - v[i, j]
            for i in range(hz - 1):
                for j in range(d):
                    gs = 0.0
                    if i >= 1:
                        gs += acc[i - 1, j]
                    if i <= hz - 3:
                        gs -= acc[i, j]
                    gv[i, j] = 2.0 * w_smooth * hz * gs + 2.0 * w_length * v[i, j]
            for i in range(1, hz - 1):
                for j in range(d):
                    g[i, j] += (gv[i - 1, j] - gv[i, j]) * inv_scale[j]
            # Adam, then the limits, then the guard's share of the step
            for i in range(1, hz - 1):
                for j in range(d):
                    m1[bi, i, j] = 0.9 * m1[bi, i, j] + 0.1 * g[i, j]
                    m2[bi, i, j] = 0.999 * m2[bi, i, j] + 0.001 * g[i, j] * g[i, j]
                    denom = np.sqrt(m2[bi, i, j]) / c2 + 1e-8
                    new = x[bi, i, j] - (lr / c1) * m1[bi, i, j] / denom
                    new = min(max(new, lower[j]), upper[j])
                    step[i, j] = new - x[bi, i, j]
            for i in range(1, hz - 1):
                share = 1.0
                for s in range(n_s):
                    near = clear[base + i, s]
                    for side in range(2):  # the motions before and after state i
                        m = i - 1 + side
                        lowest = np.inf
                        for e in range(between):
                            lowest = min(lowest, clear[base + hz + m * between + e, s])
                        near = min(near, 2.0 * lowest)
                    if out_by >= 0.0 and near < 0.0:
                        allowed = out_by - near
                    else:
                        allowed = 0.5 * max(near, 0.0) + guard_free
                    moved = 0.0
                    for j in range(d):
                        moved += abs(step[i, j]) * reach[s, j]
                    share = min(share, allowed / max(moved, 1e-12))
                for j in range(d):
                    x[bi, i, j] += step[i, j] * share
