"""Refinement: a short trajectory optimisation of sampled plans against what the robot sees.

Every candidate of a batch is optimised at once (Adam, a few dozen steps): a squared hinge on
the robot's clearance from the observed obstacles, at every state and at points between
states (a graze between two valid states is what a learned plan most often gets wrong), plus
smoothness (second differences) and length (first differences, squared: it also spaces the
states evenly); the ends are held fixed and the states projected onto the joint limits.
Clearance comes from a distance field of the observation (:class:`DistanceField`): the
image's signed distance for a disk robot, the distance to the observed points for the Panda
(its collision spheres placed by differentiable kinematics, its self-collision sphere pairs
kept apart). The planner's own check judges the result afterwards, as before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class RefineConfig:
    """``iterations`` Adam steps of size ``lr`` (a share of each joint's range); ``clearance``
    asked of the field (m, or the workspace's units); ``between``: points checked inside each
    motion; weights of the collision, smoothness and length terms; ``step_out``: see
    :func:`_tunnel_guard`."""

    iterations: int = 30
    lr: float = 0.003
    clearance: float = 0.03
    between: int = 1
    w_collision: float = 100.0
    w_smooth: float = 1.0
    w_length: float = 0.2
    # on a signed field, a sphere inside an obstacle is not held to the tunnelling guard's
    # half-clearance steps (it would creep towards the surface and never leave); the
    # planner takes it from its sampling (refine_step_out)
    step_out: bool = False
    # the states first spread evenly along the plan's own polyline (see :func:`respace`): a
    # long motion that grazes an obstacle gets states of its own for the optimiser to move
    respace: bool = False
    # an arm's whole loop (its collision cost and gradient, smoothness, Adam, the guard) by
    # one numba kernel (cdmp.cascade.refine_nb.arm_refine_steps_nb), else in torch with
    # autograd through the kinematics (the reference it is tested against; several times
    # slower)
    fast: bool = True
    # with a ``done`` test (see :func:`refine`), how often (iterations) it is asked
    check_every: int = 10


SHELL = 2.0  # cells from an occupied cell where a signed field's inside may begin


@dataclass
class DistanceField:
    """Distance to the observed obstacles on a regular grid, interpolated (bi/trilinear) in
    torch so that it has gradients. ``values (*shape)`` at the grid points ``lo + index * h``
    (axis order x, y[, z]); outside the grid the value at its border (a lower bound: the
    obstacles lie inside it)."""

    values: torch.Tensor
    lo: np.ndarray
    h: float
    signed: bool = False  # negative inside the obstacles (else a distance to their surface)

    @staticmethod
    def from_image(img: np.ndarray, bounds: np.ndarray) -> DistanceField:
        """Signed distance (negative inside) from an occupancy image ``(S, S)`` (row 0 = top)
        to the boundary of its occupied part (value >= 0.5), at the pixel centres."""
        from cdmp.cascade.guidance import image_distance_field

        bounds = np.asarray(bounds, dtype=np.float64)
        h = float((bounds[1, 0] - bounds[0, 0]) / img.shape[0])
        if not (np.asarray(img) >= 0.5).any():
            return DistanceField(torch.full((2, 2), 1e3), bounds[0], 1e3)
        out = image_distance_field(img, h).numpy()
        xy = np.flipud(out).T.copy()  # (x, y): column -> x, row from the bottom -> y
        lo = bounds[0] + 0.5 * h
        return DistanceField(torch.as_tensor(xy, dtype=torch.float32), lo, h, True)

    @staticmethod
    def from_points(
        points: np.ndarray, h: float = 0.02, pad: float = 0.2, within: np.ndarray | None = None,
        signed: bool = False, fast: bool = True,
    ) -> DistanceField:  # fmt: skip
        """Distance to the nearest observed point ``points (N, 3)``, on a grid of spacing
        ``h`` over their bounding box grown by ``pad`` and cut to ``within (2, 3)`` (where
        the robot can be): each grid point's nearest occupied cell by a Euclidean distance
        transform, then the exact distance to a point of that cell (within about a cell of
        the nearest point's). ``signed``: negative inside the obstacles, where an unsigned
        distance points nowhere useful. Inside is what the points enclose: the grid points
        at least :data:`SHELL` cells from every occupied cell that no path through such grid
        points joins to the grid's border (the occupied cells' neighbours close the gaps
        between cells that touch only at an edge or a corner; a slab a few cells thin, a
        floor that leaves the grid, is a wall, not a way in; a gap that narrow closes too, and
        what lies behind it counts as inside). Where the points close no surface (a
        camera's one-sided view) there is no inside, and the field is the unsigned one.
        ``fast``: by the numba kernels (:func:`cdmp.cascade.refine_nb.point_field_nb`), else
        by scipy's distance transform and hole filling (the reference they are tested
        against)."""
        from scipy.ndimage import binary_fill_holes, distance_transform_edt

        pts = np.asarray(points, dtype=np.float64)
        lo, hi = pts.min(0, initial=np.inf) - pad, pts.max(0, initial=-np.inf) + pad
        if within is not None:
            lo, hi = np.maximum(lo, within[0]), np.minimum(hi, within[1])
        if not len(pts) or np.any(hi <= lo):
            return DistanceField(torch.full((2, 2, 2), 1e3), np.zeros(3), 1e3)
        n = np.ceil((hi - lo) / h).astype(int) + 1
        if fast:
            from cdmp.cascade.refine_nb import point_field_nb

            d = point_field_nb(pts, lo, float(h), n.astype(np.int64), signed, SHELL)
            return DistanceField(torch.from_numpy(d), lo, h, signed)
        cell = np.clip(np.rint((pts - lo) / h).astype(int), 0, n - 1)
        rep = np.full(n, -1, dtype=np.int64)  # one point per occupied cell (its index)
        rep[tuple(cell.T)] = np.arange(len(pts))
        cells, idx = distance_transform_edt(rep < 0, return_indices=True)
        near = pts[rep[idx[0], idx[1], idx[2]]].astype(np.float32)  # (*n, 3)
        del idx
        axes = [lo[i] + h * np.arange(n[i], dtype=np.float32) for i in range(3)]
        d = np.linalg.norm(np.stack(np.meshgrid(*axes, indexing="ij"), -1) - near, axis=-1)
        if signed:  # what the points enclose, the thin walls (and their insides) closed
            core = cells >= SHELL
            inside = binary_fill_holes(~core) & core
            d[inside] = -d[inside]
        return DistanceField(torch.as_tensor(d, dtype=torch.float32), lo, h, signed)

    def __call__(self, p: torch.Tensor) -> torch.Tensor:
        """``p (..., dim)`` -> ``(...,)``."""
        dim = self.values.dim()
        shape = torch.tensor(self.values.shape, dtype=p.dtype)
        lo = torch.as_tensor(self.lo, dtype=p.dtype)
        # grid_sample's coordinates: -1 .. 1 over the grid points, last axis first
        u = (p - lo) / self.h / (shape - 1) * 2 - 1
        u = u.flip(-1).reshape(1, *([1] * (dim - 1)), -1, dim)
        vol = self.values.to(p.dtype)[None, None]
        out = torch.nn.functional.grid_sample(
            vol, u, mode="bilinear", padding_mode="border", align_corners=True
        )
        return out.reshape(p.shape[:-1])


def _panda_cost(field: DistanceField, robot, margin: float, fast: bool = False):
    """Collision cost of Panda states ``(B, P, 7)`` -> ``(cost (B,), clearance (B, P, S))``:
    squared hinges on each sphere's observed clearance and on the gaps of the self pairs the
    optimiser watches (only those within 2 cm carry gradients: the rest are far apart); and
    the spheres' reach ``(S, 7)`` (how far each moves per radian of each joint). ``fast``:
    the same cost by the numba kernel (:class:`cdmp.cascade.refine_nb.ArmCost`)."""
    sm = robot.model.torch_spheres
    reach = sm.s_local.new_tensor(robot.model.reach).float()
    if fast:
        from cdmp.cascade.refine_nb import ArmCost

        arm = ArmCost(field, robot, margin, _self_pairs(robot))
        return (lambda q: arm(q, SELF_GAP)), reach
    r = sm.s_local[:, 3].float()
    pairs = torch.as_tensor(_self_pairs(robot))

    def cost(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        w = sm.centres(q)  # (B, P, S, 3)
        clear = field(w) - r
        out = torch.relu(margin - clear).pow(2).sum((1, 2))
        if len(pairs):
            a, c = pairs[:, 0], pairs[:, 1]
            with torch.no_grad():
                gap = (w[..., a, :] - w[..., c, :]).norm(dim=-1) - r[a] - r[c]
                bi, pi, ki = torch.nonzero(gap < SELF_GAP + 0.02, as_tuple=True)
            if len(bi):
                wa, wc = w[bi, pi, a[ki]], w[bi, pi, c[ki]]
                g = (wa - wc).norm(dim=-1) - r[a[ki]] - r[c[ki]]
                per = torch.relu(SELF_GAP - g).pow(2)
                out = out + torch.zeros_like(out).index_add(0, bi, per)
        return out, clear.detach()

    return cost, reach


def _collision(field: DistanceField, robot, margin: float, fast: bool = True):
    """The collision cost of states ``(B, P, D)`` -> ``(cost (B,), clearance (B, P, S))``
    for a disk (its centre's clearance, ``S = 1``) or the Panda (:func:`_panda_cost`), and
    how far the robot's points move per unit of each coordinate (``(S, D)``; None for a
    disk: as far as its state)."""
    if robot.dof != 2:
        return _panda_cost(field, robot, margin, fast)
    rad = float(getattr(robot, "radius", 0.0))

    def collision(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        clear = field(q) - rad
        return torch.relu(margin - clear).pow(2).sum(1), clear.detach()[..., None]

    return collision, None


def clearance_descent(
    states: np.ndarray, field: DistanceField, robot, margin: float = 0.03
) -> np.ndarray:
    """The direction ``(M, D)`` in which each of ``states (M, D)`` gains clearance fastest
    from the observed obstacles (and from itself): minus the gradient of refinement's
    collision hinge (:class:`RefineConfig`'s ``clearance`` asked), through the robot's
    kinematics; zero where a state already has that clearance."""
    q = torch.as_tensor(np.asarray(states), dtype=torch.float32)[None].requires_grad_(True)
    collision, _ = _collision(field, robot, margin)
    cost, _ = collision(q)
    cost.sum().backward()
    return -q.grad[0].double().numpy()


SELF_GAP = 0.005  # m, kept between the spheres of a watched self pair


def _self_pairs(robot) -> np.ndarray:
    """The self-collision sphere pairs the optimiser keeps apart: those of link pairs that
    no distance table covers (a table's pair, e.g. link 5 against the hand, overlaps as
    spheres in every configuration)."""
    m = robot.model
    if not len(m.pairs):
        return np.zeros((0, 2), np.int64)
    tab_id = m.table_arrays[0]
    la, lb = m.s_link[m.pairs[:, 0]], m.s_link[m.pairs[:, 1]]
    return m.pairs[tab_id[la, lb] < 0]


def field_for(obs: np.ndarray, robot, cfg, signed: bool = False) -> DistanceField:
    """The distance field of an observation (:func:`cdmp.learned.observe.observe`); a point
    cloud's ``signed`` where its points close a surface (:meth:`DistanceField.from_points`),
    an image's always."""
    if cfg.obs == "image":
        return DistanceField.from_image(obs, robot.bounds)
    from cdmp.learned.observe import obstacle_points

    return DistanceField.from_points(obstacle_points(obs), within=REACH, signed=signed)


# where the Panda's spheres can be (base at the origin): a grid beyond this is never asked
REACH = np.array([[-1.3, -1.3, -0.7], [1.3, 1.3, 1.7]])


GUARD_FREE = 0.003  # m a sphere may always move per step (less than a thin wall's width)


def _tunnel_guard(
    step, clear, reach, h: int, between: int, out_by: float | None = None
) -> torch.Tensor:
    """Per inner state, the share ``(B, H - 2, 1)`` of its step that keeps every sphere
    moving less than half its observed clearance there and at the points beside it (plus
    :data:`GUARD_FREE`): an optimiser that jumps across a thin surface sees no cost on the
    other side (a cloud's field is a distance to its points; signed, it still has no inside
    in a wall thinner than its cells). With ``out_by`` (a signed field), a sphere inside an
    obstacle may move as far as its depth there plus ``out_by``: out, not through."""
    b = clear.shape[0]
    at = clear[:, :h]  # (B, H, S) the states, then the points between them
    mid = clear[:, h:].reshape(b, h - 1, between, -1).amin(2)  # (B, H - 1, S)
    # a point between two states moves half as far as one of them does
    near = torch.minimum(at[:, 1:-1], 2 * torch.minimum(mid[:, :-1], mid[:, 1:]))
    allowed = 0.5 * near.clamp(min=0.0) + GUARD_FREE
    if out_by is not None:
        allowed = torch.where(near < 0, out_by - near, allowed)
    if reach is None:
        moved = step.norm(dim=-1, keepdim=True)  # (B, H - 2, 1)
    else:
        moved = step.abs() @ reach.T  # (B, H - 2, S)
    share = (allowed / moved.clamp(min=1e-12)).amin(-1, keepdim=True)
    return share.clamp(max=1.0)


def respace(trajs: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """Plans ``trajs (B, H, D)`` with their states spread evenly by length along each plan's
    polyline (motions measured in units of ``scale (D,)``), ends kept -> ``(B, H, D)``. Every
    new state lies on the old polyline; a vertex between two new states is cut off (by at
    most a new motion's length)."""
    b, h, d = trajs.shape
    seg = ((trajs[:, 1:] - trajs[:, :-1]) / scale).norm(dim=-1)  # (B, H - 1)
    cum = torch.cat([torch.zeros(b, 1, dtype=seg.dtype), seg.cumsum(1)], 1)  # (B, H)
    at = torch.linspace(0, 1, h, dtype=seg.dtype)[None] * cum[:, -1:]  # (B, H)
    i = (torch.searchsorted(cum.contiguous(), at.contiguous(), right=True) - 1).clamp(0, h - 2)
    frac = ((at - cum.gather(1, i)) / seg.gather(1, i).clamp(min=1e-12)).clamp(0, 1)
    a = trajs.gather(1, i[..., None].expand(b, h, d))
    z = trajs.gather(1, (i + 1)[..., None].expand(b, h, d))
    out = a + frac[..., None] * (z - a)
    out[:, 0], out[:, -1] = trajs[:, 0], trajs[:, -1]
    return out


def refine(
    trajs: np.ndarray, field: DistanceField, robot, cfg: RefineConfig = RefineConfig(),
    stop=None, done=None,
) -> np.ndarray:  # fmt: skip
    """Optimise plans ``trajs (B, H, D)`` (ends fixed) -> ``(B, H, D)`` float64. ``stop``: a
    callable that says when time is up (the iterate so far is returned). ``done``: a
    callable given the iterate ``(B, H, D)`` every ``cfg.check_every`` iterations; when it
    says True that iterate is returned at once (e.g. one of its plans passes the planner's
    check: the rest of the steps are not needed)."""
    x0 = torch.as_tensor(np.asarray(trajs), dtype=torch.float32)
    b, h, d = x0.shape
    if h < 3 or cfg.iterations <= 0:
        return np.asarray(trajs, dtype=np.float64)
    lower = torch.as_tensor(robot.lower, dtype=torch.float32)
    upper = torch.as_tensor(robot.upper, dtype=torch.float32)
    margin = cfg.clearance
    if d == 2:  # a disk: its centre stays its radius inside the workspace box
        rad = float(getattr(robot, "radius", 0.0))
        lower, upper = lower + rad, upper - rad
    # an arm's whole loop in one numba kernel (fast), else in torch (the reference)
    arm_nb = cfg.fast and d != 2
    collision, reach = (None, None) if arm_nb else _collision(field, robot, margin, cfg.fast)
    # a signed field: a sphere inside an obstacle may step out as far as the clearance asked
    out_by = margin if field.signed and cfg.step_out else None
    span = upper - lower
    scale = span / span.mean()  # one step size for every joint, in units of its range
    if cfg.respace:
        x0 = respace(x0, scale)
    if arm_nb:
        return _refine_arm_nb(x0, np.asarray(trajs, dtype=np.float64), field, robot, cfg,
                              margin, out_by, scale, lower, upper, float(span.mean()), stop,
                              done)  # fmt: skip
    inner = x0[:, 1:-1].clone().requires_grad_(True)
    opt = torch.optim.Adam([inner], lr=cfg.lr * float(span.mean()))
    t = torch.linspace(0, 1, cfg.between + 2)[1:-1]
    ends = np.asarray(trajs, dtype=np.float64)[:, [0, -1]]  # (B, 2, D), exactly as given
    for it in range(cfg.iterations):
        if stop is not None and stop():
            break
        x = torch.cat([x0[:, :1], inner, x0[:, -1:]], 1)
        if done is not None and it > 0 and it % cfg.check_every == 0:
            now = x.detach().double().numpy()
            now[:, 0], now[:, -1] = ends[:, 0], ends[:, 1]
            if done(now):
                break
        mid = x[:, :-1, None] + t[None, None, :, None] * (x[:, 1:] - x[:, :-1])[:, :, None]
        pts = torch.cat([x, mid.reshape(b, -1, d)], 1)
        hinge, clear = collision(pts)
        cost = cfg.w_collision * hinge
        v = (x[:, 1:] - x[:, :-1]) / scale
        acc = v[:, 1:] - v[:, :-1]
        cost = cost + cfg.w_smooth * acc.pow(2).sum((1, 2)) * h
        cost = cost + cfg.w_length * v.pow(2).sum((1, 2))
        opt.zero_grad(set_to_none=True)
        cost.sum().backward()
        before = inner.detach().clone()
        opt.step()
        with torch.no_grad():
            step = torch.maximum(torch.minimum(inner, upper), lower) - before
            share = _tunnel_guard(step, clear, reach, h, cfg.between, out_by)
            inner.copy_(before + step * share)
    out = torch.cat([x0[:, :1], inner.detach(), x0[:, -1:]], 1).double().numpy()
    out[:, 0], out[:, -1] = trajs[:, 0], trajs[:, -1]
    return out


NB_CHUNK = 5  # the numba loop's steps between two looks at the clock


def _refine_arm_nb(
    x0, trajs, field, robot, cfg, margin, out_by, scale, lower, upper, span_mean, stop, done
) -> np.ndarray:  # fmt: skip
    """:func:`refine`'s loop for an arm by :func:`cdmp.cascade.refine_nb.
    arm_refine_steps_nb` (the same steps in float64), ``NB_CHUNK`` steps at a time between
    the clock's ``stop`` and, every ``cfg.check_every`` steps, ``done``. ``x0 (B, H, D)``:
    the plans as the loop starts them (respaced); ``trajs``: as given (their ends are
    returned exactly)."""
    from cdmp.cascade.refine_nb import ArmCost, arm_refine_steps_nb, thread_parts

    arm = ArmCost(field, robot, margin, _self_pairs(robot))
    x = np.ascontiguousarray(x0.double().numpy())
    b, h, d = x.shape
    m1, m2 = np.zeros_like(x), np.zeros_like(x)
    reach = np.ascontiguousarray(robot.model.reach, dtype=np.float64)
    inv_scale = 1.0 / scale.double().numpy()
    parts = thread_parts(b * (h + (h - 1) * cfg.between))
    lo_, hi_ = lower.double().numpy(), upper.double().numpy()
    ends = trajs[:, [0, -1]]
    taken = 0
    while taken < cfg.iterations:
        if stop is not None and stop():
            break
        if done is not None and taken > 0 and taken % cfg.check_every == 0:
            now = x.copy()
            now[:, 0], now[:, -1] = ends[:, 0], ends[:, 1]
            if done(now):
                break
        to_check = cfg.check_every - taken % cfg.check_every
        n = min(NB_CHUNK, to_check, cfg.iterations - taken)
        arm_refine_steps_nb(x, n, taken, m1, m2, cfg.lr * span_mean, inv_scale, lo_, hi_,
                            cfg.w_collision, cfg.w_smooth, cfg.w_length, cfg.between, reach,
                            GUARD_FREE, -1.0 if out_by is None else float(out_by),
                            *arm.chain, arm.s_link, arm.s_local, arm.below, arm.values, arm.lo,
                            arm.h, arm.margin, arm.pa, arm.pb, SELF_GAP, parts)  # fmt: skip
        taken += n
    out = x.copy()
    out[:, 0], out[:, -1] = ends[:, 0], ends[:, 1]
    return out
