"""What the robot sees, and collision checks against what it sees (not the true geometry).
Shared by every learned planner (the cascade and the learned baselines).

For ``disk2d`` the observation is a top-down occupancy image (the paper's 2D observation).
A problem that carries its own ``pointcloud`` is rasterised into such an image (outlines
filled), so a user's sensor data replaces cdmp's rendering.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from cdmp.geometry import Scene2D, render_occupancy
from cdmp.geometry.sampling3d import (
    PLAIN,
    GridCover,
    SurfacePatches,
    scene_points,
    scene_points_rows,
    surface_grid_patches,
)
from cdmp.types import Obstacle, Problem


def observe_image(
    problem: Problem, bounds: np.ndarray, size: int = 64, grow: float = 0.0
) -> np.ndarray:
    """``(size, size)`` float32 occupancy in [0, 1] (row 0 = top); ``grow``: the scene's
    obstacles drawn that much larger (not a problem's own cloud)."""
    if problem.pointcloud is not None:
        return rasterize_points(np.asarray(problem.pointcloud)[:, :2], bounds, size)
    return render_occupancy(Scene2D.from_obstacles(problem.obstacles), bounds, size, grow)


def rasterize_points(points: np.ndarray, bounds: np.ndarray, size: int = 64) -> np.ndarray:
    from scipy.ndimage import binary_fill_holes

    lo, hi = np.asarray(bounds[0], float), np.asarray(bounds[1], float)
    px = (hi - lo) / size
    col = np.clip(((points[:, 0] - lo[0]) / px[0]).astype(int), 0, size - 1)
    row = np.clip(((hi[1] - points[:, 1]) / px[1]).astype(int), 0, size - 1)
    img = np.zeros((size, size), bool)
    img[row, col] = True
    return binary_fill_holes(img).astype(np.float32)


@dataclass
class ImageChecker:
    """Validity of disk states and motions against an occupancy image.

    The image is anti-aliased (``render_occupancy``): a grey pixel's value ``v`` tells the
    signed distance at its centre, ``(0.5 - v) * pixel``, and a full one lies at least half a
    pixel inside. Since a signed distance is 1-Lipschitz, ``min_c |p - c| + sdf(c)`` over the
    occupied pixel centres ``c`` estimates the distance from ``p`` to the obstacles from
    above; a state is valid when that exceeds ``radius + margin``. The estimate is tight
    where a centre lies on the way from ``p`` to the obstacle's nearest point. At the end of
    an obstacle thinner than a pixel the nearest recorded centre can be a pixel away from
    that way, and the estimate a pixel too large (0.99 pixel measured); an image drawn with
    the obstacles grown by ``grown`` (half a pixel: every obstacle point then has recorded
    centres all round it) records the distance at more centres, each centre's offset adds
    ``grown`` back, and the excess stays under half a pixel (0.48 measured over 1,000 scenes
    of the five layouts: ``benchmarks/image_agreement.py --grow``).
    Motions are sampled at a quarter pixel (or ``step``). A binary image (no grey levels, e.g.
    rasterised points) is treated the same way, conservatively.

    ``states_valid`` takes the minimum over every occupied centre that can reach the
    threshold (a numba kernel over the pixels around each state: :func:`image_clear_nb`);
    ``distance`` estimates the distance itself from the ``k`` nearest centres.
    """

    grid: np.ndarray  # (S, S) distance at each occupied pixel centre (<= 0.5 px + grown), inf
    bounds: np.ndarray
    radius: float
    margin: float
    pixel: float
    k: int = 12
    step: float = 0.0  # motions are sampled this far apart (0: a quarter pixel)
    # () -> the same check on a finer image of the scene, where the scene can be drawn again
    # (a problem's obstacles, not a user's points); None otherwise
    finer: Callable[[], ImageChecker] | None = field(default=None, repr=False, compare=False)

    @staticmethod
    def from_image(
        img: np.ndarray, bounds: np.ndarray, radius: float, margin: float = 0.0, step: float = 0.0,
        grown: float = 0.0,
    ) -> ImageChecker:  # fmt: skip
        """The check of ``img (S, S)`` drawn by ``render_occupancy`` (with ``grow=grown``: its
        distances are then the grown obstacles', and ``grown`` is added back)."""
        bounds = np.asarray(bounds, float)
        v = np.asarray(img, dtype=np.float64)
        pix = float(((bounds[1] - bounds[0]) / v.shape[0]).mean())
        grid = np.where(v >= 1.0, -0.5, 0.5 - v) * pix + grown
        grid[v <= 0.0] = np.inf
        return ImageChecker(grid, bounds, radius, margin, pix, step=step)

    @functools.cached_property
    def _centres(self):
        """``(tree of the occupied centres, their offsets (M,))``; the tree None if none."""
        from scipy.spatial import cKDTree

        rows, cols = np.nonzero(np.isfinite(self.grid))
        if not len(rows):
            return None, np.zeros(0)
        lo, hi = self.bounds
        px = (hi - lo) / self.grid.shape[0]
        centres = np.c_[lo[0] + (cols + 0.5) * px[0], hi[1] - (rows + 0.5) * px[1]]
        return cKDTree(centres), self.grid[rows, cols]

    def distance(self, q: np.ndarray) -> np.ndarray:
        """Estimated distance from points ``q (N, 2)`` to the observed obstacles (from the
        ``k`` nearest occupied centres)."""
        tree, offset = self._centres
        if tree is None:
            return np.full(len(q), np.inf)
        k = min(self.k, len(offset))
        d, i = tree.query(q, k=k)
        if k == 1:
            d, i = d[:, None], i[:, None]
        return (d + offset[i]).min(axis=1)

    def states_valid(self, q: np.ndarray) -> np.ndarray:
        q = np.ascontiguousarray(np.asarray(q, dtype=np.float64).reshape(-1, 2))
        lo, hi = self.bounds
        r = self.radius
        inside = np.all((q >= lo + r) & (q <= hi - r), axis=1)
        return inside & image_clear_nb(q, self.grid, lo, hi, r + self.margin)

    def clearance(self, q: np.ndarray, cap: float) -> np.ndarray:
        """By how much each state of ``q (N, 2)`` passes the check, capped at ``cap``: the
        image estimate's excess over ``radius + margin``, or the disk's distance inside the
        workspace's walls, the smaller (> 0 where :meth:`states_valid` accepts, but for
        states exactly on the walls' limit). 1-Lipschitz in the state, so a straight motion
        of length ``L`` between states of clearance ``a`` and ``b`` stays valid wherever
        ``a + b > L`` (used by :mod:`cdmp.learned.grid2d`)."""
        q = np.ascontiguousarray(np.asarray(q, dtype=np.float64).reshape(-1, 2))
        lo, hi = self.bounds
        return image_clearances_nb(q, self.grid, lo, hi, self.radius, self.radius + self.margin,
                                   cap)  # fmt: skip

    def motion_sampling(self) -> tuple[float, str]:
        """How :meth:`motions_valid` samples a motion: (step, metric)."""
        return self.step or 0.25 * self.pixel, "l2"

    def motions_valid(self, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
        step, metric = self.motion_sampling()
        return sampled_motions_valid(self.states_valid, qa, qb, step, 2, metric)


@nb.njit(cache=True)
def image_clear_nb(
    q: np.ndarray, grid: np.ndarray, lo: np.ndarray, hi: np.ndarray, thresh: float
) -> np.ndarray:
    """``q (N, 2)`` -> ``(N,)``: ``min_c |q - c| + grid[c] > thresh`` over the occupied pixel
    centres ``c`` of ``grid (S, S)`` (row 0 at the top; ``inf`` where empty). Only centres
    within ``thresh`` plus the largest offset can reach the threshold, so only the pixels
    around each point are visited."""
    out = np.empty(q.shape[0], dtype=np.bool_)
    for i in range(q.shape[0]):
        # cap: any positive value (the estimate's excess is only compared with 0)
        out[i] = image_value_nb(q[i, 0], q[i, 1], grid, lo, hi, thresh, 1e-12) > 0.0
    return out


@nb.njit(cache=True)
def image_value_nb(
    x: float, y: float, grid: np.ndarray, lo: np.ndarray, hi: np.ndarray, thresh: float,
    cap: float,
) -> float:  # fmt: skip
    """``min(cap, min_c |p - c| + grid[c] - thresh)`` at the point ``p = (x, y)``: by how
    much :func:`image_clear_nb`'s estimate clears ``thresh`` there (<= 0: refused). A min of
    1-Lipschitz functions, so 1-Lipschitz itself; only the pixels within ``thresh + cap``
    plus the largest offset are visited."""
    s = grid.shape[0]
    px, py = (hi[0] - lo[0]) / s, (hi[1] - lo[1]) / s
    reach = thresh + cap + 0.5 * max(px, py)
    c0 = max(0, int(np.floor((x - reach - lo[0]) / px - 0.5)))
    c1 = min(s - 1, int(np.ceil((x + reach - lo[0]) / px - 0.5)))
    r0 = max(0, int(np.floor((hi[1] - y - reach) / py - 0.5)))
    r1 = min(s - 1, int(np.ceil((hi[1] - y + reach) / py - 0.5)))
    best = cap
    for r in range(r0, r1 + 1):
        dy = hi[1] - (r + 0.5) * py - y
        for c in range(c0, c1 + 1):
            off = grid[r, c]
            if off == np.inf:
                continue
            dx = lo[0] + (c + 0.5) * px - x
            v = np.sqrt(dx * dx + dy * dy) + off - thresh
            if v < best:
                best = v
                if best <= 0.0:
                    return best
    return best


@nb.njit(cache=True)
def image_clearance_nb(
    x: float, y: float, grid: np.ndarray, lo: np.ndarray, hi: np.ndarray, radius: float,
    thresh: float, cap: float,
) -> float:  # fmt: skip
    """:meth:`ImageChecker.clearance` of the disk's centre at ``(x, y)``: the smaller of its
    distance inside the workspace ``[lo, hi]`` (less ``radius``) and :func:`image_value_nb`
    (only where the first is positive)."""
    walls = min(x - lo[0], hi[0] - x, y - lo[1], hi[1] - y) - radius
    if walls <= 0.0:
        return walls
    return min(walls, image_value_nb(x, y, grid, lo, hi, thresh, cap))


@nb.njit(cache=True)
def image_clearances_nb(
    q: np.ndarray, grid: np.ndarray, lo: np.ndarray, hi: np.ndarray, radius: float,
    thresh: float, cap: float,
) -> np.ndarray:  # fmt: skip
    """:func:`image_clearance_nb` at every point of ``q (N, 2)`` -> ``(N,)``."""
    out = np.empty(q.shape[0])
    for i in range(q.shape[0]):
        out[i] = image_clearance_nb(q[i, 0], q[i, 1], grid, lo, hi, radius, thresh, cap)
    return out


class TruthChecker:
    """Ground truth, when the user asks for it (``--collision-check truth``)."""

    sampled = False  # motions as the robot's check has them (certified for the Panda)

    def __init__(self, robot, problem: Problem):
        self.c = robot.bind(problem.obstacles)

    def states_valid(self, q):
        return self.c.states_valid(q)

    def motions_valid(self, qa, qb):
        return self.c.motions_valid(qa, qb)

    def for_search(self) -> TruthChecker:
        """The robot's own cheaper check for a tree search (sampled motions, where the true
        one certifies them), as a planner against the truth would search: the path is
        certified after."""
        if not hasattr(self.c, "for_search"):
            return self
        import copy

        out = copy.copy(self)
        out.c, out.sampled = self.c.for_search(), True
        return out

    def state_fn(self):
        return self.c.state_fn()

    def motion_fn(self):
        return self.c.motion_fn()


def sampled_motions_valid(states_valid, qa, qb, step: float, dim: int, metric: str) -> np.ndarray:
    """Straight motions ``qa[i] -> qb[i]`` ``(N, dim)`` checked by a batched ``states_valid``
    at states no more than ``step`` apart, measured by ``metric`` (``"l2"`` or ``"max"``:
    the largest coordinate step) -> ``(N,)`` bool. Each motion is sampled at its own count,
    ``max(2, ceil(length / step) + 1)`` evenly spaced states from end to end (not at the
    batch's longest motion's: a grid search's path of hundreds of short motions and one
    long one was sampled hundreds of times too often), all in one call."""
    qa = np.asarray(qa, dtype=np.float64).reshape(-1, dim)
    qb = np.asarray(qb, dtype=np.float64).reshape(-1, dim)
    if not len(qa):
        return np.ones(0, dtype=bool)
    d = np.linalg.norm(qb - qa, axis=1) if metric == "l2" else np.abs(qb - qa).max(axis=1)
    n = np.maximum(2, np.ceil(d / step).astype(np.int64) + 1)
    first = np.cumsum(n) - n  # each motion's first sample
    which = np.repeat(np.arange(len(qa)), n)
    t = (np.arange(int(n.sum())) - first[which]) / (n[which] - 1)
    pts = qa[which] + t[:, None] * (qb - qa)[which]
    return np.logical_and.reduceat(states_valid(pts), first)


def violations_many(checker, trajs: np.ndarray) -> np.ndarray:
    """:func:`violations` of many plans at once, ``trajs (M, H, D)`` -> ``(M, H)`` bool: one
    batched call per check instead of one per plan, the same answer as plan by plan (a
    sampled motion check samples each motion at its own count, as :func:`violations`
    does)."""
    trajs = np.asarray(trajs, dtype=np.float64)
    m, h, dim = trajs.shape
    if h >= 2 and hasattr(checker, "paths_valid"):  # its motions check their ends
        ok = checker.paths_valid(trajs)
        bad = np.zeros((m, h), dtype=bool)
        bad[:, :-1] |= ~ok
        bad[:, 1:] |= ~ok
        return bad
    bad = ~checker.states_valid(trajs.reshape(-1, dim)).reshape(m, h)
    if h < 2:
        return bad
    qa, qb = trajs[:, :-1], trajs[:, 1:]
    if hasattr(checker, "motion_sampling"):  # each motion at its own count, in one call
        step, metric = checker.motion_sampling()
        a, b = qa.reshape(-1, dim), qb.reshape(-1, dim)
        ok = sampled_motions_valid(checker.states_valid, a, b, step, dim, metric)
        ok = ok.reshape(m, h - 1)
    else:
        ok = checker.motions_valid(qa.reshape(-1, dim), qb.reshape(-1, dim)).reshape(m, h - 1)
    bad[:, :-1] |= ~ok
    bad[:, 1:] |= ~ok
    return bad


def violations(checker, traj: np.ndarray) -> np.ndarray:
    """``traj (H, D)`` -> ``(H,)`` bool: the state is invalid or a motion touching it is."""
    if len(traj) > 1 and hasattr(checker, "paths_valid"):
        return violations_many(checker, np.asarray(traj)[None])[0]
    bad = ~checker.states_valid(traj)
    if len(traj) > 1:
        m = ~checker.motions_valid(traj[:-1], traj[1:])
        bad[:-1] |= m
        bad[1:] |= m
    return bad


# --------------------------------------------------------------------------------------------
# point clouds (panda): MπNets' labelled cloud; checks against the observed obstacle points
# --------------------------------------------------------------------------------------------


ROBOT, OBSTACLE, TARGET = 0.0, 1.0, 2.0  # the label column of a cloud (TARGET: MπNets')


def observe_points(
    obstacles: Sequence[Obstacle],
    q_start: np.ndarray,
    rng: np.random.Generator,
    n_scene: int = 4096,
    n_robot: int = 2048,
    noise: float = 0.0,
    dropout: float = 0.0,
) -> np.ndarray:
    """MπNets' observation: labelled points ``(n_scene + n_robot, 4)`` (x, y, z, label).

    ``noise``: std (m) of Gaussian sensor noise; ``dropout``: share of scene points lost (the
    survivors are resampled with replacement so that the size stays fixed)."""
    from cdmp.robots.panda.surface import robot_points  # numba: loaded for the Panda only

    pts = scene_points(obstacles, n_scene, rng)
    if dropout > 0 and len(pts):
        keep = pts[rng.random(len(pts)) >= dropout]
        pts = keep[rng.integers(0, len(keep), n_scene)] if len(keep) else pts
    if noise > 0:
        pts = pts + rng.normal(0, noise, pts.shape)
    rob = robot_points(q_start, n_robot, rng)
    return np.concatenate(
        [np.c_[rob, np.full(len(rob), ROBOT)], np.c_[pts, np.full(len(pts), OBSTACLE)]]
    )


def observe_points_rows(
    arrays: dict[str, np.ndarray],
    q_start: np.ndarray,
    rng: np.random.Generator,
    n_scene: int = 4096,
    n_robot: int = 2048,
) -> np.ndarray:
    """:func:`observe_points` (no noise or dropout) for many rows: packed obstacles as in
    :func:`~cdmp.geometry.sampling3d.scene_points_rows`, ``q_start (P, 7)`` -> labelled
    clouds ``(P, n_robot + n_scene, 4)``, robot points first."""
    from cdmp.robots.panda.surface import robot_points_rows

    rob = robot_points_rows(np.asarray(q_start, dtype=np.float64), n_robot, rng)
    pts = scene_points_rows(arrays, n_scene, rng)
    p = len(rob)
    return np.concatenate(
        [
            np.concatenate([rob, np.full((p, n_robot, 1), ROBOT)], 2),
            np.concatenate([pts, np.full((p, n_scene, 1), OBSTACLE)], 2),
        ],
        1,
    )


def observe_cloud(
    problem: Problem, rng: np.random.Generator, n_scene: int = 4096, n_robot: int = 2048
) -> np.ndarray:
    """Labelled points ``(n_scene + n_robot, 4)`` (x, y, z, label: 0 robot, 1 obstacle).

    A problem's own ``pointcloud`` is used instead of sampling: with 4 columns as given, with
    3 columns as obstacle points (resampled to ``n_scene``), robot points added at the start.
    """
    if problem.pointcloud is None:
        return observe_points(problem.obstacles, problem.start, rng, n_scene, n_robot)
    pc = np.asarray(problem.pointcloud, dtype=np.float64)
    if pc.shape[1] == 4:
        return pc
    from cdmp.robots.panda.surface import robot_points

    pick = rng.choice(len(pc), n_scene, replace=len(pc) < n_scene)
    rob = robot_points(problem.start, n_robot, rng)
    return np.concatenate(
        [np.c_[rob, np.zeros(n_robot)], np.c_[pc[pick], np.full(n_scene, OBSTACLE)]]
    )


def obstacle_points(cloud: np.ndarray) -> np.ndarray:
    """The obstacle points ``(M, 3)`` of a cloud: all of an unlabelled ``(N, 3)`` one, the
    obstacle-labelled rows of a labelled ``(N, 4)`` one (:func:`observe_points`; neither the
    robot's nor a target's)."""
    pts = np.asarray(cloud, dtype=np.float64)
    if pts.shape[1] != 4:
        return pts
    return pts[np.abs(pts[:, 3] - OBSTACLE) < 0.5, :3]


class CloudChecker:
    """Panda validity against observed obstacle points: every collision sphere must be more
    than its radius + its margin from every observed point (a hashed grid of the points,
    queried in numba: :mod:`cdmp.learned.cloud_kernels`); joint limits and self-collision
    are the robot's own model (the robot knows itself), its motions checked as the robot
    checks them. The base (a link no joint moves) is left out: where it is, it is in every
    state.

    With ``cover`` (the points are :func:`~cdmp.geometry.sampling3d.surface_grid`'s, which
    promises :class:`~cdmp.geometry.sampling3d.GridCover`), each sphere's margin is what
    keeps it ``margin`` clear of the true surfaces, and motions are certified by
    conservative advancement: a plan this check passes touches no obstacle anywhere along
    it (a sphere wholly inside an obstacle, out of sight of its surface, aside). Without a
    cover (random points, a user's cloud), every sphere asks for ``margin`` and nothing is
    promised. :meth:`for_screening` and :meth:`for_search` sample motions instead, for
    ranking and for a tree search whose path the full check certifies after."""

    CELL = 0.04  # m, the grid's cells: about a sphere's radius plus the margin
    NEAR = 0.1  # rad (max joint distance): how near an end its spheres' relief holds
    END_SLACK = 1e-4  # m: how much deeper than at an end a sphere in the points may be there
    KEEP = 100_000  # certified motions remembered (then forgotten at once)
    END_TRIES = 8  # times an end's mesh margins are lowered to clear the end (_end_clear)
    # seconds one advance of the certificate is first taken to cost (then measured): what
    # turns the time left (``time_left``) into the advances a call may take
    ADVANCE_S = 1e-3

    def __init__(
        self,
        points: np.ndarray,
        robot,
        margin: float = 0.01,
        ends: np.ndarray | None = None,
        cover: GridCover | None = None,
        normals: np.ndarray | None = None,
    ):
        """``ends (E, 7)``: the problem's start and goal (free by contract, and perhaps
        nearer a surface than the margin): at one a sphere asks only for half the clearance
        it has there, and for its whole margin from :attr:`NEAR` away on. ``normals``: each
        point's supporting normal ``(M, 3)``, or what each stands for (a
        :class:`~cdmp.geometry.sampling3d.SurfacePatches`: :func:`check_points_normals`),
        with a ``cover``: a robot whose spheres cover its meshes (MoveIt's Panda) then has
        what its spheres flag settled by the mesh triangles they hold (the mesh layer,
        :func:`~cdmp.learned.cloud_kernels._mesh_value`), each keeping ``margin`` clear; with
        the layer the ends relieve the meshes that way, not the spheres (a sphere let into
        the points at a grasp would pass a mesh microns from the obstacle unasked)."""
        from cdmp.learned.cloud_kernels import (
            PointGrid,
            mesh_clearances_nb,
            sphere_clearances_nb,
        )

        m = robot.model
        # a link no joint moves (the base) is where it is in every state: its contact with
        # the scene is the scene's, not the plan's, and the observation cannot improve on the
        # start's check of it
        kin = m.kinematics()
        moving = m.reach.any(axis=1)  # a sphere that some joint moves
        s_link = np.ascontiguousarray(m.s_link[moving])
        s_local = np.ascontiguousarray(m.s_local[moving])
        radii = s_local[:, 3]
        self.margins = (cover.margins(radii, margin) if cover is not None
                        else np.full(len(radii), float(margin)))  # fmt: skip
        self.cover = cover
        pts = obstacle_points(points)
        layer = normals is not None and cover is not None and getattr(robot, "exact", False)
        rho = cover.rho if layer else 0.0
        # points no sphere can come within its margin of, in any configuration, are dropped
        far = m.max_extent + max(float(self.margins.max(initial=0.0)), rho + margin)
        keep = np.einsum("ij,ij->i", pts, pts) <= far * far
        self.points = pts = pts[keep]
        self.grid = PointGrid.build(pts, self.CELL)
        self.mesh_layer = layer and len(pts) > 0
        self.robot = robot
        self.alone = robot.bind([])
        self.margin = margin
        self.sampled = False  # motions certified (False) or sampled at resolution (True)
        # sampled: the robot's own check (limits, self-collision) at every sample (True) or at
        # the plan's states alone (False: the screening's, for ranking)
        self.own_checked = True
        self.resolution = robot.resolution  # rad, between a sampled motion's states
        # () -> seconds the plan has left (None: no budget). Where it runs out inside a
        # certificate, the motions left undecided are refused, not remembered
        self.time_left = None
        self._advance_s = self.ADVANCE_S
        self.advances_used = np.zeros(0, np.int64)
        grid = self.grid.arrays() + (_mesh_arrays(m, moving, normals, keep, self.grid, rho)
                                     if self.mesh_layer else _no_mesh(len(s_link)))  # fmt: skip
        ends = np.zeros((0, 7)) if ends is None else np.asarray(ends, np.float64)
        self.ends = ends.reshape(-1, 7)
        # with the mesh layer the spheres are not relieved: a sphere let into the points near
        # an end (MoveIt's, around a grasp) would pass its mesh there unasked, and that mesh
        # may be microns from the obstacle (so its mesh decides, with its relief below)
        self.relief = np.tile(self.margins, (len(self.ends), 1))
        if not self.mesh_layer:
            cap = float(self.margins.max(initial=0.0))
            relief = np.array([sphere_clearances_nb(e, kin, s_link, s_local, cap, grid,
                                                    len(m.origin)) for e in self.ends])  # fmt: skip
            # half the clearance there: the end stays clear, with room to leave it certified.
            # A sphere that already reaches into the points at an end may reach in no deeper
            # near that end than it does there
            clear = relief.reshape(len(self.ends), len(s_link))
            relief = np.where(clear >= 0.0, 0.5 * clear, clear - self.END_SLACK)
            self.relief = np.clip(relief, -0.9 * radii, self.margins)
        # the mesh layer's margin (each sphere's mesh keeps ``margin`` clear), relieved at
        # the ends the same way from its certificate there
        mesh_margin = np.full(len(s_link), float(margin))
        mesh_relief = np.tile(mesh_margin, (len(self.ends), 1))  # no layer: nothing relieved
        if self.mesh_layer:
            mesh = np.array([mesh_clearances_nb(e, kin, s_link, s_local, float(margin), grid,
                                                len(m.origin)) for e in self.ends])  # fmt: skip
            mesh = mesh.reshape(len(self.ends), len(s_link))
            mesh = np.where(mesh >= 0.0, 0.5 * mesh, mesh - self.END_SLACK)
            mesh_relief = np.clip(mesh, -(radii + rho + margin), mesh_margin)
            for e, q in enumerate(self.ends):
                mesh_relief[e] = self._end_clear(q, mesh_relief[e], -(radii + rho + margin),
                                                 kin, s_link, s_local, grid,
                                                 len(m.origin))  # fmt: skip
        self._args = (kin, s_link, s_local, m.link_ball,
                      np.concatenate([self.margins, mesh_margin]), grid, len(m.origin),
                      self.ends, np.ascontiguousarray(np.concatenate([self.relief, mesh_relief],
                                                                     axis=1)),
                      self.NEAR)  # fmt: skip
        # the speed bounds of conservative advancement: in any configuration, and taken at
        # each state it stops at
        self._reach = np.ascontiguousarray(m.reach[moving])
        self._link_reach = np.ascontiguousarray(m.link_reach, dtype=np.float64)
        self._chain = tuple(np.ascontiguousarray(a[moving]) for a in m.chain_reach)
        # a cheaper check a tree search may use instead (its path certified by this one)
        self.search: CloudChecker | None = None
        self._known: dict[bytes, bool] = {}  # motion (its two states' bytes) -> valid

    def _end_clear(self, q, mm, floor, kin, s_link, s_local, grid, n_links) -> np.ndarray:
        """The mesh layer's margins ``mm (S,)`` at an end ``q``, lowered (no lower than
        ``floor (S,)``) where the end itself would not pass with them: a sphere whose mesh
        reaches into the points there is given :attr:`END_SLACK` more than its certificate,
        but the layer's bounds are not exactly the certificate less the margin (a larger or
        smaller margin changes which of its stages decides), so that may not clear the end
        it relieves. Each such margin is lowered by what its value there lacks of
        ``END_SLACK``, a few times at most: ``(S,)``."""
        from cdmp.learned.cloud_kernels import mesh_values_nb

        mm = np.array(mm, dtype=np.float64)
        for _ in range(self.END_TRIES):
            v = mesh_values_nb(q, kin, s_link, s_local, mm, self.END_SLACK, grid, n_links)
            short = (v <= 0.0) & (mm > floor)
            if not short.any():
                break
            mm[short] = np.maximum(mm[short] - (self.END_SLACK - v[short]), floor[short])
        return mm

    def states_valid(self, q: np.ndarray) -> np.ndarray:
        from cdmp.learned.cloud_kernels import cloud_states_clear_nb

        q = np.ascontiguousarray(np.asarray(q, dtype=np.float64).reshape(-1, 7))
        ok = cloud_states_clear_nb(q, *self._args) if len(self.points) else np.ones(len(q), bool)
        idx = np.nonzero(ok)[0]
        ok[idx] = self.alone.states_valid(q[idx])
        return ok

    def motions_valid(self, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
        """Straight motions ``qa[i] -> qb[i] (N, 7)`` -> ``(N,)``: certified (or, for
        :meth:`for_screening` and :meth:`for_search`, sampled) clear of the points, and valid
        under the robot's own motion check."""
        from cdmp.learned.cloud_kernels import cloud_sampled_motions_nb

        qa = np.ascontiguousarray(np.asarray(qa, dtype=np.float64).reshape(-1, 7))
        qb = np.ascontiguousarray(np.asarray(qb, dtype=np.float64).reshape(-1, 7))
        if self.sampled and self.own_checked and self._own_confirmed:
            return self._sampled_confirmed(qa, qb)
        if self.sampled and not (self.own_checked and self._own_in_kernel):
            return self.paths_valid(np.stack([qa, qb], axis=1))[:, 0]  # as a one-motion plan
        if self.sampled:  # both checks at each sample, in one kernel
            return cloud_sampled_motions_nb(qa, qb, self.resolution, *self._args, self._own())
        # a planner asks again about the motions it keeps (repair re-counts a whole plan
        # after mending a window of it): each answer is kept
        keys = [a.tobytes() + b.tobytes() for a, b in zip(qa, qb)]
        known = self._known
        ok = np.array([known.get(k, False) for k in keys], dtype=bool)
        new = np.array([k not in known for k in keys], dtype=bool)
        if new.any():
            fresh, used = self._certified(qa[new], qb[new])
            decided = used >= 0
            idx = np.nonzero(fresh)[0]
            if len(idx):  # the robot's own motion check (between samples too)
                fresh[idx] = self.alone.motions_valid(qa[new][idx], qb[new][idx])
            ok[new] = fresh
            if len(known) > self.KEEP:
                known.clear()
            new_keys = (k for k, n in zip(keys, new) if n)
            known.update((k, f) for k, f, d in zip(new_keys, fresh.tolist(), decided) if d)
        return ok

    def _certified(self, qa: np.ndarray, qb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Motions ``qa[i] -> qb[i] (N, 7)`` certified clear of the points within the time
        left -> ``(certified (N,) bool, advances (N,) int64)``, -1 advances where the budget
        left a motion undecided (refused); also kept as :attr:`advances_used`."""
        from cdmp.learned.cloud_kernels import cloud_motions_certified_nb
        from cdmp.robots.panda.robot import CERTIFIED_MIN_STEP

        used = np.zeros(len(qa), np.int64)
        self.advances_used = used
        if not len(self.points):
            return np.ones(len(qa), bool), used
        budget = 1 << 62
        left = self.time_left() if self.time_left is not None else np.inf
        if np.isfinite(left):
            budget = max(int(left / self._advance_s), 0)
        t0 = time.perf_counter()
        ok = cloud_motions_certified_nb(qa, qb, *self._args, self._reach, self._link_reach,
                                        *self._chain, CERTIFIED_MIN_STEP, self.resolution,
                                        budget, used)  # fmt: skip
        n = int(np.maximum(used, 0).sum())
        if n >= 50:  # the cost of an advance here, from a call long enough to tell
            self._advance_s = 0.5 * self._advance_s + 0.5 * (time.perf_counter() - t0) / n
        return ok, used

    def paths_valid(self, trajs: np.ndarray) -> np.ndarray:
        """Each plan's motions ``trajs (M, H, 7)`` -> ``(M, H - 1)``: :meth:`motions_valid`
        of ``trajs[:, :-1] -> trajs[:, 1:]`` (sampled: each state checked against the points
        once). A motion is valid only if both its ends are, so a plan's states need no check
        of their own (:func:`violations_many`)."""
        from cdmp.learned.cloud_kernels import cloud_paths_clear_nb, motion_samples

        trajs = np.ascontiguousarray(np.asarray(trajs, dtype=np.float64))
        m, h, _ = trajs.shape
        qa, qb = trajs[:, :-1].reshape(-1, 7), trajs[:, 1:].reshape(-1, 7)
        if not self.sampled:
            return self.motions_valid(qa, qb).reshape(m, h - 1)
        counts = motion_samples(qa, qb, self.resolution)
        ok = (cloud_paths_clear_nb(trajs, counts.reshape(m, h - 1), *self._args).ravel()
              if len(self.points) else np.ones(len(qa), bool))  # fmt: skip
        if not self.own_checked:  # the robot's own check at the plan's states alone
            own = self.alone.states_valid(trajs.reshape(-1, 7)).reshape(m, h)
            return ok.reshape(m, h - 1) & own[:, :-1] & own[:, 1:]
        idx = np.nonzero(ok)[0]  # the robot's own state check at the same samples
        if len(idx):
            n = counts[idx]
            rows = np.repeat(idx, n)
            first = np.concatenate([[0], np.cumsum(n)[:-1]])
            t = (np.arange(n.sum()) - np.repeat(first, n)) / np.repeat(n - 1, n)
            q = (1.0 - t)[:, None] * qa[rows] + t[:, None] * qb[rows]
            ok[idx] = np.logical_and.reduceat(self.alone.states_valid(q), first)
        return ok.reshape(m, h - 1)

    @property
    def _own_in_kernel(self) -> bool:
        """Whether the robot's own state check can run inside the cloud kernel: a robot
        checked by its spheres alone (the legacy Panda). One whose spheres are confirmed
        exactly (MoveIt's: its fitted spheres overlap at some joints in every
        configuration) is asked at the same samples through its own check instead."""
        from cdmp.robots.panda.robot import PandaChecker

        return isinstance(self.alone, PandaChecker)

    def _own(self) -> tuple:
        """The robot's own state check's arguments (an empty scene)."""
        return self.alone._args()

    @property
    def _own_confirmed(self) -> bool:
        """A robot whose own check is spheres confirmed exactly (MoveIt's Panda): its sampled
        motions run in :func:`~cdmp.learned.cloud_kernels.cloud_motion_resolve_nb`, which
        settles what the spheres flag by the distance tables and leaves only the rest to
        FCL."""
        from cdmp.robots.panda.robot import ConfirmedChecker

        return isinstance(self.alone, ConfirmedChecker)

    def _sampled_confirmed(self, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
        """Sampled motions ``qa[i] -> qb[i] (N, 7)`` -> ``(N,)`` for a confirmed robot: the
        verdicts of :meth:`paths_valid` on each as a one-motion plan, one kernel call per
        motion (and per sample the kernel leaves to the exact check)."""
        one = self._confirmed_fn()
        return np.array([one(a, b) for a, b in zip(qa, qb)], dtype=bool)

    def _confirmed_fn(self):
        """``fn(a (7,), b (7,)) -> bool``: one sampled motion of a confirmed robot, its
        argument tuples made once."""
        from cdmp.learned.cloud_kernels import cloud_motion_resolve_nb

        alone, args, res_step = self.alone, self._args, self.resolution
        own, res = alone.spheres._args(), alone._resolve_args()
        q = np.empty(self.alone.model.dof)

        def fn(a, b) -> bool:
            first = 0
            while True:
                code, k = cloud_motion_resolve_nb(a, b, res_step, first, *args, own, res, q)
                if code != 2:
                    return code == 0
                if alone._exact():  # what the tables and triangles leave: FCL
                    return False
                first = k + 1

        return fn

    def state_fn(self):
        """``fn(q) -> bool`` for one state (any indexable ``q``): a planner's inner loop."""
        from cdmp.learned.cloud_kernels import cloud_states_clear_nb

        args, own, q = self._args, self.alone.state_fn(), np.empty((1, 7))

        def fn(s) -> bool:
            for i in range(7):
                q[0, i] = s[i]
            return bool(cloud_states_clear_nb(q, *args)[0]) and own(s)

        return fn

    def motion_fn(self):
        """``fn(a, b) -> bool`` for one motion: :meth:`motions_valid`, without its batch
        overhead."""
        from cdmp.learned.cloud_kernels import cloud_sampled_motions_nb

        qa, qb = np.empty((1, 7)), np.empty((1, 7))
        if self.sampled and self.own_checked and self._own_confirmed:
            one = self._confirmed_fn()

            def check() -> bool:
                return one(qa[0], qb[0])
        elif self.sampled and not self._own_in_kernel:

            def check() -> bool:
                return bool(self.motions_valid(qa, qb)[0])
        elif self.sampled:
            args, res, own = self._args, self.resolution, self._own()

            def check() -> bool:
                return bool(cloud_sampled_motions_nb(qa, qb, res, *args, own)[0])
        else:
            alone = self.alone.motion_fn()

            def check() -> bool:
                return bool(self._certified(qa, qb)[0][0]) and alone(qa[0], qb[0])

        def fn(s1, s2) -> bool:
            for i in range(7):
                qa[0, i] = s1[i]
                qb[0, i] = s2[i]
            return check()

        return fn

    SCREEN_COARSER = 6  # the screening check's motion samples: this times fewer

    def for_search(self) -> CloudChecker:
        """The same check with motions sampled at the robot's resolution, the robot's own
        collisions tested at the samples (not certified: several times cheaper): for a tree
        search, whose path the full check certifies after (:meth:`OMPLExpert.plan_checked`).
        With :attr:`search`, that check's instead."""
        import copy

        if self.search is not None:
            return self.search.for_search()
        c = copy.copy(self)
        c.sampled = True
        return c

    def for_ranking(self) -> CloudChecker:
        """:meth:`for_search` with the robot's own collisions tested at the plan's states
        only: for ranking candidates that the full check then certifies in turn. A count
        under it is still a lower bound of the full check's (what it misses between states,
        certification finds), so the best candidate certified is the same."""
        c = self.for_search()
        c.own_checked = False
        return c

    def for_screening(self) -> CloudChecker:
        """:meth:`for_search`, sampled :attr:`SCREEN_COARSER` times less finely, the robot's
        own collisions tested at the plan's states only: for ranking many candidates, not
        for passing one."""
        c = self.for_ranking()
        c.resolution = self.resolution * self.SCREEN_COARSER
        return c


def _mesh_arrays(model, moving: np.ndarray, normals: np.ndarray, keep: np.ndarray, grid,
                 rho: float) -> tuple:  # fmt: skip
    """The kernels' mesh layer for the ``moving`` spheres: ``((normals (M, 3), kinds (M,),
    axes (M, 2, 3), half-edges (M, 2)`` of the points' patches in the grid's order
    (:class:`~cdmp.geometry.sampling3d.SurfacePatches`; bare normals ``(M, 3)``: plain
    points), ``triangles (T, 3, 3) link frames, start (S + 1,), index (K,), rho, hull vertices
    (H, 3) link frames, hull start (S + 1,), triangles' bounding balls (T, 4)), buffers)``:
    each sphere's triangles (:attr:`PandaModel.sphere_triangles`) and the vertices of their
    convex hull (the robot's part made once per model: 60 ms)."""
    cache = model.__dict__.setdefault("_cloud_mesh_layer", {})
    key = np.asarray(moving, bool).tobytes()
    if key not in cache:
        cache[key] = _mesh_model_arrays(model, moving)
    tris, t_start, t_index, hull, h_start, ball = cache[key]
    if not isinstance(normals, SurfacePatches):  # bare normals: each point's plane alone
        normals = SurfacePatches.of(np.asarray(normals, dtype=np.float64).reshape(-1, 3), PLAIN)
    pat = normals.take(np.nonzero(keep)[0][grid.order])
    longest = max(1, int(np.diff(t_start).max(initial=0)))
    widest = max(1, int(np.diff(h_start).max(initial=0)))
    return ((np.ascontiguousarray(pat.normal), np.ascontiguousarray(pat.kind, np.int64),
             np.ascontiguousarray(pat.axes), np.ascontiguousarray(pat.half), tris, t_start,
             t_index, float(rho), hull, h_start, ball),
            (np.empty((widest, 3)), np.empty((longest, 3, 3)), np.empty((longest, 4))))  # fmt: skip


def _mesh_model_arrays(model, moving: np.ndarray) -> tuple:
    """The robot's part of :func:`_mesh_arrays`: ``(triangles, start, index, hull vertices,
    hull start, bounding balls)``."""
    from scipy.spatial import ConvexHull, QhullError

    tris, start, index = model.sphere_triangles
    lists = [index[start[k] : start[k + 1]] for k in np.nonzero(moving)[0]]
    t_start = np.concatenate([[0], np.cumsum([len(x) for x in lists])]).astype(np.int64)
    t_index = (np.concatenate(lists) if lists else np.zeros(0)).astype(np.int64)
    hulls = []
    for x in lists:
        v = np.unique(tris[x].reshape(-1, 3), axis=0)
        try:
            v = v[ConvexHull(v).vertices] if len(v) >= 4 else v
        except QhullError:  # flat or degenerate: all of its vertices
            pass
        hulls.append(v)
    h_start = np.concatenate([[0], np.cumsum([len(v) for v in hulls])]).astype(np.int64)
    hull = np.concatenate(hulls) if hulls else np.zeros((0, 3))
    centre = tris.mean(axis=1)
    ball = np.c_[centre, np.linalg.norm(tris - centre[:, None], axis=2).max(axis=1)]
    return (np.ascontiguousarray(tris, dtype=np.float64), t_start, t_index,
            np.ascontiguousarray(hull, dtype=np.float64), h_start,
            np.ascontiguousarray(ball))  # fmt: skip


def _no_mesh(n_spheres: int) -> tuple:
    """:func:`_mesh_arrays` of no layer (the kernels skip it)."""
    none = np.zeros(n_spheres + 1, np.int64)
    return ((np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros((0, 2, 3)), np.zeros((0, 2)),
             np.zeros((0, 3, 3)), none, np.zeros(0, np.int64), 0.0,
             np.zeros((0, 3)), none, np.zeros((0, 4))),
            (np.empty((1, 3)), np.empty((1, 3, 3)), np.empty((1, 4))))  # fmt: skip


def observe(problem: Problem, robot, cfg, rng: np.random.Generator) -> np.ndarray:
    """The observation a model of config ``cfg`` takes (``cfg.obs``: ``"image"`` of
    ``cfg.image_size`` pixels, or ``"points"``: a labelled cloud of ``cfg.n_scene_points`` +
    ``cfg.n_robot_points``) -> ``(S, S)`` or ``(N, 4)`` float32."""
    if cfg.obs == "image":
        return observe_image(problem, robot.bounds, cfg.image_size)
    return observe_cloud(problem, rng, cfg.n_scene_points, cfg.n_robot_points).astype(np.float32)


def check_points(obs: np.ndarray, problem: Problem | None, spacing: float) -> np.ndarray:
    """:func:`check_points_normals` without the normals."""
    return check_points_normals(obs, problem, spacing)[0]


def check_points_normals(
    obs: np.ndarray, problem: Problem | None, spacing: float
) -> tuple[np.ndarray, SurfacePatches | None]:
    """The obstacle points ``(M, 3)`` a point-cloud check is made on: a problem's own cloud
    whole (the network sees a resampled ``n_scene_points`` of it), else for ``spacing`` > 0
    an even grid of that spacing on the scene's surfaces (the sensor looked at more closely
    than the network's input: 4,096 random points over a 3 x 3 m floor leave gaps of 3 cm
    and more, room for a finger to slip through; the grid leaves none wider than
    ``spacing / sqrt(2)``), else the network's observation ``obs``. With what each point of
    the grid stands for (:class:`~cdmp.geometry.sampling3d.SurfacePatches`: its supporting
    normal, as a depth camera gives, and its face's cell: what the mesh layer of
    :class:`CloudChecker` needs), None for a cloud (its normals are not known)."""
    if problem is not None and problem.pointcloud is not None:
        return obstacle_points(problem.pointcloud), None
    if spacing > 0 and problem is not None:
        return surface_grid_patches(problem.obstacles, spacing)
    return obstacle_points(obs), None


def check_cover(
    problem: Problem | None, spacing: float, points: np.ndarray | None = None
) -> GridCover | None:
    """What :func:`check_points` of the same arguments (``points``: what it returned)
    promises a sphere check: the even grid's :class:`GridCover`; for a problem's own cloud,
    the plain bound at its estimated gaps (:meth:`GridCover.from_points`: a sensor's cloud
    promises nothing, and ``check_margin`` alone, a millimetre, would be no margin at all);
    for the network's input (``spacing`` 0, a diagnostic) None: ``check_margin`` alone."""
    if problem is None:
        return None
    if problem.pointcloud is not None:
        pts = obstacle_points(problem.pointcloud) if points is None else points
        return GridCover.from_points(pts)
    if spacing <= 0:
        return None
    return GridCover.of(problem.obstacles, spacing)


# How much larger (in pixels) a check's own drawing of the scene draws the obstacles (see
# ImageChecker): with it the estimate's excess over the distance stays under half a pixel,
# where at the end of an obstacle thinner than a pixel it reached a whole one
CHECK_GROW_PX = 0.5


def drawn_image_check(
    problem: Problem, robot, size: int, margin: float, step: float,
    grow_px: float = CHECK_GROW_PX,
):  # fmt: skip
    """The image check of ``problem``'s scene drawn at ``size`` pixels a side (the obstacles
    grown by ``grow_px`` of its pixel, and that given back in the check; a problem's own
    cloud is rasterised, not drawn), with its ``finer`` look: the scene drawn at twice the
    size, the margin and the motions' sampling step halved with the pixel (the same safety
    in pixels, so as conservative)."""
    grow = 0.0
    if problem.pointcloud is None:
        grow = grow_px * float(np.mean((robot.upper - robot.lower) / size))
    img = observe_image(problem, robot.bounds, size, grow)
    checker = ImageChecker.from_image(img, robot.bounds, float(robot.radius), margin, step,
                                      grown=grow)  # fmt: skip
    checker.finer = functools.partial(
        drawn_image_check, problem, robot, 2 * size, 0.5 * margin, 0.5 * step, grow_px
    )
    return checker


def observed_checker(
    obs: np.ndarray, robot, cfg, margin: float, problem: Problem | None = None, image: int = 0,
    points: np.ndarray | None = None, cover: GridCover | None = None,
    normals: np.ndarray | None = None, search_spheres: str = "",
):  # fmt: skip
    """A checker against what the robot sees (``obs`` from :func:`observe`), asking for
    ``margin`` of clearance. ``image`` > 0: a 2D check on its own rendering of the scene at
    ``image`` pixels a side (finer than the network's input: tighter, and conservative with
    a margin of two thirds of its pixel); a problem that brings its own point cloud is
    checked on the observation itself (a sparse cloud leaves gaps in a fine raster). A point
    cloud model is checked on ``points`` when given (:func:`check_points`, with what they
    promise: ``cover``, :func:`check_cover`; their ``normals``, for the mesh layer), else on
    ``obs``. ``search_spheres`` (with the mesh layer): the sphere set a tree search checks
    with instead (e.g. ``urdf``, the spherized URDF's: tight, not conservative), its path
    certified by the full check."""
    if cfg.obs == "image":
        radius = float(getattr(robot, "radius", 0.0))
        step = 0.0
        if image and problem is not None and problem.pointcloud is None:
            # motions sampled as on the network's image (a quarter of its pixel): the margin
            # of the finer image covers what the disk sweeps between the samples
            step = 0.25 * float(np.mean((robot.upper - robot.lower) / obs.shape[0]))
            return drawn_image_check(problem, robot, image, margin, step)
        return ImageChecker.from_image(obs, robot.bounds, radius, margin, step)
    ends = None if problem is None else np.stack([problem.start, problem.goal])
    pts = obs if points is None else points
    checker = CloudChecker(pts, robot, margin, ends, cover, normals)
    if checker.mesh_layer and search_spheres:
        # the tree search on tight spheres that promise nothing (the mesh layer's check is
        # several times dearer near contact); the path it finds is certified by the full
        # check and mended where refused
        tight = type(robot)(robot.goal_tolerance, robot.resolution, robot.description,
                            search_spheres)  # fmt: skip
        checker.search = CloudChecker(pts, tight, margin, ends, cover)
    return checker
