"""The Franka Panda behind the ``Robot`` protocol."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from cdmp.geometry.shapes3d import Scene3D
from cdmp.robots.panda.collision import (
    PandaModel,
    certified_flags_nb,
    certified_reach_nb,
    motion_resolve_nb,
    motions_valid_nb,
    resolve_many_nb,
    resolve_nb,
    states_valid_nb,
)
from cdmp.robots.panda.kinematics import DEFAULT_DESCRIPTION
from cdmp.robots.panda.speeds import _lasts
from cdmp.types import Obstacle

MOTION_RESOLUTION = 0.02  # rad, max joint step between checked states of a sampled motion
# rad (largest joint): a certified motion whose clearance allows less than this advance is
# called colliding (it passes within about a hundredth of a millimetre of contact; at 1e-4 a
# motion into a problem's own goal 0.08 mm from an obstacle, clear when sampled at 2,001
# states, could not be certified)
CERTIFIED_MIN_STEP = 1e-5
# m: where a sphere comes this close to something, the exact check's march bounds that pair
# by the meshes' exact distance instead (FCL)
EXACT_TAU = 0.01


@functools.cache
def _model(description: str, spheres: str = "fitted") -> PandaModel:
    return PandaModel(description, spheres)


@dataclass(frozen=True)
class PandaChecker:
    """The Panda bound to one scene."""

    model: PandaModel
    scene: Scene3D
    margin: float = 0.0
    resolution: float = MOTION_RESOLUTION
    self_collision: bool = True
    certified: bool = True

    def _pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """The self pairs checked, grouped (``pairs``, ``pairs_start``): none without
        self-collision."""
        m = self.model
        if self.self_collision:
            return m.pairs, m.pairs_start
        return m.pairs[:0], m.pairs_start[:1] * 0

    def _args(self):
        m, s = self.model, self.scene
        prs, start = self._pairs()
        robot = (*m.kinematics(), m.s_link, m.s_local, m.link_ball, prs, start)
        scene = (s.cuboids, s.cylinders, s.spheres, s.balls)
        return (*robot, *scene, m.lower, m.upper, self.margin)

    def states_valid(self, q: np.ndarray) -> np.ndarray:
        q = np.ascontiguousarray(q, dtype=np.float64).reshape(-1, self.model.dof)
        return states_valid_nb(q, *self._args())

    def _certified_args(self, tables: bool = False):
        m, s = self.model, self.scene
        prs, start = self._pairs()
        tabs = m.table_arrays if tables else m.no_tables
        return (CERTIFIED_MIN_STEP, m.kinematics(), m.s_link, m.s_local, m.link_ball, prs, start,
                (s.cuboids, s.cylinders, s.spheres, s.balls), m.lower, m.upper, self.margin,
                m.reach, m.chain_reach, tabs)  # fmt: skip

    def motions_valid(self, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
        """Straight motions ``qa[i] -> qb[i] (N, 7)`` -> ``(N,)``: certified free by the
        spheres' clearance (conservative advancement, :func:`certified_reach_nb`),
        or, with ``certified=False``, sampled at ``resolution`` rad."""
        qa = np.ascontiguousarray(qa, dtype=np.float64).reshape(-1, self.model.dof)
        qb = np.ascontiguousarray(qb, dtype=np.float64).reshape(-1, self.model.dof)
        if self.certified:
            s0 = np.zeros(len(qa))
            return certified_reach_nb(qa, qb, s0, *self._certified_args(), False) >= 1.0
        return motions_valid_nb(qa, qb, self.resolution, *self._args())

    def for_search(self) -> PandaChecker:
        """The same check with motions sampled at ``resolution`` (not certified): a tree
        search tries thousands of motions, and the path it returns is certified after."""
        return replace(self, certified=False)

    def with_margin(self, margin: float) -> PandaChecker:
        return PandaChecker(self.model, self.scene, self.margin + margin, self.resolution,
                            self.self_collision, self.certified)  # fmt: skip

    def state_fn(self):
        args = self._args()
        dof = self.model.dof
        q = np.empty((1, dof))

        def fn(s) -> bool:
            for i in range(dof):
                q[0, i] = s[i]
            return bool(states_valid_nb(q, *args)[0])

        return fn

    def motion_fn(self):
        dof = self.model.dof
        qa, qb = np.empty((1, dof)), np.empty((1, dof))
        if self.certified:
            cargs, s0 = self._certified_args(), np.zeros(1)

            def check(a, b):
                return certified_reach_nb(a, b, s0, *cargs, False)[0] >= 1.0
        else:
            args, res = self._args(), self.resolution

            def check(a, b):
                return motions_valid_nb(a, b, res, *args)[0]

        def fn(s1, s2) -> bool:
            for i in range(dof):
                qa[0, i] = s1[i]
                qb[0, i] = s2[i]
            return bool(check(qa, qb))

        return fn


class ConfirmedChecker:
    """Conservative spheres first, the meshes exactly (FCL) for what they call colliding: a
    state is valid when the spheres say so (they cover the meshes), or when the meshes, within
    the limits, touch neither the scene (nor come within ``margin`` of it) nor themselves.
    Only what the spheres flag pays for the exact check."""

    def __init__(self, spheres: PandaChecker, mesh):
        self.spheres = spheres
        self.mesh = mesh  # cdmp.robots.meshes.MeshCollision bound to the same scene
        self.model = m = spheres.model
        self.margin = spheres.margin
        self.resolution = spheres.resolution
        self.self_collision = spheres.self_collision
        sc = spheres.scene
        self._scene = (sc.cuboids, sc.cylinders, sc.spheres)
        self._frames = np.empty((len(m.origin), 3, 4))
        self._env = np.empty((len(m.origin), sc.n_obstacles), dtype=np.bool_)
        self._self = np.empty(len(m.pairs), dtype=np.bool_)
        self._pair_links = m.s_link[m.pairs] if len(m.pairs) else np.zeros((0, 2), np.int64)
        # the certified march's flags: link-obstacle pairs, self pair groups
        self._flags = (np.zeros((len(m.origin), max(sc.n_obstacles, 1)), dtype=np.bool_),
                       np.zeros(max(len(m.pairs_start) - 1, 1), dtype=np.bool_))  # fmt: skip
        self._link_mesh = np.zeros((2, len(m.origin)))

    def _resolve_args(self):
        m = self.model
        return (m.kinematics(), (m.s_link, m.s_local, m.pairs),
                (*self._scene, self.spheres.scene.balls), self.margin, self.self_collision,
                (self._frames, self._env, self._self), m.table_arrays,
                m.sphere_triangles)  # fmt: skip

    def _exact(self) -> bool:
        """The meshes' verdict on the pairs :func:`resolve_nb` left flagged (frames placed):
        the balls cover the meshes, so no other pair can touch."""
        links, obs = np.nonzero(self._env)
        if len(links):
            self.mesh.place(self._frames, set(links.tolist()))
        for la, o in zip(links, obs):
            if self.mesh.link_hits(int(la), int(o), self.margin):
                return True
        if self.self_collision and self._self.any():
            pairs = sorted({(int(a), int(b)) for a, b in self._pair_links[self._self]})
            self.mesh.place(self._frames, {lk for pr in pairs for lk in pr})
            return any(self.mesh.links_touch(a, b) for a, b in pairs)
        return False

    def _collides(self, q: np.ndarray) -> bool:
        """A state the spheres flag (within the limits): certificates first, then FCL."""
        code = resolve_nb(np.ascontiguousarray(q, dtype=np.float64), *self._resolve_args())
        return code == 1 or (code == 2 and self._exact())

    def _within(self, q: np.ndarray) -> np.ndarray:
        return np.all((q >= self.model.lower) & (q <= self.model.upper), axis=-1)

    def states_valid(self, q: np.ndarray) -> np.ndarray:
        q = np.ascontiguousarray(q, dtype=np.float64).reshape(-1, self.model.dof)
        ok = self.spheres.states_valid(q)
        cand = np.nonzero(~ok & self._within(q))[0]
        if not len(cand):
            return ok
        args = self._resolve_args()
        codes = resolve_many_nb(np.ascontiguousarray(q[cand]), *args)
        ok[cand[codes == 0]] = True
        for i in cand[codes == 2]:  # what the certificates leave to the exact check
            resolve_nb(q[i], *args)
            ok[i] = not self._exact()
        return ok

    def _motion(self, a: np.ndarray, b: np.ndarray) -> bool:
        m, sc = self.model, self.spheres.scene
        a = np.ascontiguousarray(a, dtype=np.float64)
        b = np.ascontiguousarray(b, dtype=np.float64)
        q = np.empty(m.dof)
        first = 0
        while True:
            code, k = motion_resolve_nb(
                a, b, self.resolution, first, m.kinematics(), (m.s_link, m.s_local, m.pairs),
                m.link_ball, m.pairs_start, (*self._scene, sc.balls), m.lower, m.upper,
                self.margin, self.self_collision, (self._frames, self._env, self._self),
                m.table_arrays, m.sphere_triangles, q,
            )  # fmt: skip
            if code != 2:
                return code == 0
            if self._exact():
                return False
            first = k + 1

    def motions_valid(self, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
        """Straight motions ``qa[i] -> qb[i] (N, 7)`` -> ``(N,)``, certified: the spheres'
        conservative advancement (the distance tables for the pairs they cover) wherever the
        spheres are clear; where they are within :data:`EXACT_TAU` of something, the
        meshes' exact distances (FCL) bound the advance for those pairs
        (:meth:`_exact_step`). With a non-certified sphere layer (:meth:`for_search`),
        sampled at ``resolution`` rad, exact where the spheres flag."""
        qa = np.ascontiguousarray(qa, dtype=np.float64).reshape(-1, self.model.dof)
        qb = np.ascontiguousarray(qb, dtype=np.float64).reshape(-1, self.model.dof)
        if self.spheres.certified and not self.spheres.scene.n_obstacles:
            # the robot alone (its own check beside an observed one): its motions seldom
            # collide, and the samples would ask the exact layer at nearly every state
            # (MoveIt's spheres overlap at the wrist in every configuration), so the march
            # alone decides; it refuses what the samples would
            ok = np.ones(len(qa), dtype=bool)
        else:
            sampled = replace(self.spheres, certified=False)
            ok = sampled.motions_valid(qa, qb)
            for i in np.nonzero(~ok)[0]:  # the samples reject most colliding motions cheaply
                ok[i] = self._motion(qa[i], qb[i])
        if not self.spheres.certified:
            return ok
        args = self.spheres._certified_args(tables=True)
        # the march skips what the motion does not move, so its ends must be valid
        idx = np.nonzero(ok)[0]
        # a plan's motions share their ends: each state checked once
        ends, back = np.unique(np.concatenate([qa[idx], qb[idx]]), axis=0, return_inverse=True)
        valid = self.states_valid(ends)[back.ravel()]
        ok[idx] = valid[: len(idx)] & valid[len(idx) :]
        floor = CERTIFIED_MIN_STEP / np.maximum(np.abs(qb - qa).max(axis=1), 1e-12)
        s = np.zeros(len(qa))
        active = np.nonzero(ok)[0]
        known: dict[int, dict] = {}  # per motion: the exact certificates still standing
        while len(active):
            r = certified_reach_nb(qa[active], qb[active], s[active], *args, True)
            ok[active[r < 0.0]] = False
            stuck = (r >= 0.0) & (r < 1.0)
            more = []
            for i, at in zip(active[stuck], r[stuck]):
                q = (1.0 - at) * qa[i] + at * qb[i]
                ds = self._exact_step(q, qb[i] - qa[i], 1.0 - at, at, known.setdefault(i, {}))
                if ds >= 1.0 - at:
                    continue
                if ds < floor[i]:  # touching, or a graze too close to certify
                    ok[i] = False
                    continue
                s[i] = at + ds
                more.append(i)
            active = np.array(more, dtype=np.int64)
        return ok

    def _exact_step(self, q: np.ndarray, dq: np.ndarray, cap: float, at: float = 0.0,
                    known: dict | None = None) -> float:  # fmt: skip
        """The share of ``dq`` certified free from ``q`` (at most ``cap``): the spheres bound
        what is farther than :data:`EXACT_TAU`, the meshes' exact distances the rest (a link's
        mesh points move at most ``link_reach @ |dq|``, and at most at the speed of the
        spheres that cover them taken at ``q``; two links close at most at the speeds of the
        joints that move one but not the other, or at the sum of theirs). -1 when they touch.

        ``q`` is the share ``at`` of the motion; ``known`` (pair -> share) holds how far
        along the same motion each pair's exact distance, taken at an earlier step, still
        certifies it: a pair whose certificate outlasts the step is not measured again
        (written here)."""
        known = {} if known is None else known
        m, sp = self.model, self.spheres
        sc = sp.scene
        prs, start = sp._pairs()
        env, grp = self._flags  # written by the kernel
        m0, m1 = self._link_mesh  # written by the kernel
        ds = certified_flags_nb(
            np.ascontiguousarray(q), np.ascontiguousarray(dq), cap, m.kinematics(), m.s_link,
            m.s_local, m.link_ball, prs, start, (sc.cuboids, sc.cylinders, sc.spheres, sc.balls),
            self.margin, m.reach, m.chain_reach, m.table_arrays, EXACT_TAU, env, grp,
            self._frames, self._link_mesh,
        )  # fmt: skip
        if ds < 0.0:
            return -1.0
        links, obs = np.nonzero(env[:, : sc.n_obstacles])
        pairs = sorted({(int(m.s_link[prs[start[g], 0]]), int(m.s_link[prs[start[g], 1]]))
                        for g in np.nonzero(grp)[0]})  # fmt: skip
        # what an earlier exact distance still certifies past this step is not measured again
        # (ds only shrinks below, so a pair passed over here still lasts the final step)
        env_pairs = [(int(la), int(o)) for la, o in zip(links, obs)
                     if known.get((int(la), int(o)), -1.0) < at + ds]  # fmt: skip
        pairs = [pr for pr in pairs if known.get(("self", *pr), -1.0) < at + ds]
        if not env_pairs and not pairs:
            return ds
        self.mesh.place(
            self._frames, {la for la, _ in env_pairs} | {lk for pr in pairs for lk in pr}
        )
        # a mesh point moves at most as fast as the spheres that cover it: in any configuration
        # (link_reach), and at the speed taken at q that grows along the motion (m0, m1)
        speed = m.link_reach * np.abs(dq)  # (L, dof): per joint
        for la, o in env_pairs:
            d = self.mesh.link_distance(la, o) - self.margin
            v, v0, v1 = speed[la].sum(), m0[la], m1[la]
            if d <= 0.0:
                return -1.0
            lasts = _lasts(d, v, v0, v1) if v > 0 else np.inf
            known[(la, o)] = at + lasts
            ds = min(ds, lasts)
        for la, lb in pairs:
            d = self.mesh.links_distance(la, lb)
            if d <= 0.0:
                return -1.0
            a, b = m.link_reach[la] > 0, m.link_reach[lb] > 0
            # the joints that move one link but not the other, or both links' own speeds
            v = speed[la][a & ~b].sum() + speed[lb][b & ~a].sum()
            v0, v1 = m0[la] + m0[lb], m1[la] + m1[lb]
            lasts = _lasts(d, v, v0, v1) if v > 0 else np.inf
            known[("self", la, lb)] = at + lasts
            ds = min(ds, lasts)
        return ds

    def for_search(self) -> ConfirmedChecker:
        """:meth:`PandaChecker.for_search` with the exact layer."""
        return ConfirmedChecker(self.spheres.for_search(), self.mesh)

    def with_margin(self, margin: float) -> ConfirmedChecker:
        return ConfirmedChecker(self.spheres.with_margin(margin), self.mesh)

    def state_fn(self):
        dof = self.model.dof
        fast = self.spheres.state_fn()
        q = np.empty(dof)

        def fn(s) -> bool:
            if fast(s):
                return True
            for i in range(dof):
                q[i] = s[i]
            return bool(self._within(q)) and not self._collides(q)

        return fn

    def motion_fn(self):
        dof = self.model.dof
        qa, qb = np.empty((1, dof)), np.empty((1, dof))

        def fn(s1, s2) -> bool:
            for i in range(dof):
                qa[0, i], qb[0, i] = s1[i], s2[i]
            return bool(self.motions_valid(qa, qb)[0])

        return fn


@functools.cache
def _joint_limits() -> dict:
    """Franka's velocity, acceleration and jerk limits (``assets/robots/panda/
    joint-limits.json``), read once."""
    import json

    from cdmp.robots.panda.kinematics import asset_dir

    return json.loads((asset_dir() / "joint-limits.json").read_text())


class Panda:
    """The Panda of a robot description (default: MoveIt's, as MotionBenchMaker uses it):
    7 joint angles within the URDF's limits, checked by the description's spheres."""

    name = "panda"
    dof = 7
    # the longest edge a tree planner (RRT-Connect) grows by default, rad: 2.7x the plans/s
    # of OMPL's default on panda-mixed, and it solves 9 of the 10 MotionBenchMaker bookshelf
    # problems that timed out with it (docs/panda.md)
    planner_range = 0.5

    def __init__(
        self,
        goal_tolerance: float = 0.01,
        resolution: float = MOTION_RESOLUTION,
        description: str = DEFAULT_DESCRIPTION,
        spheres: str = "fitted",
        exact: bool | None = None,
    ):
        """``description``: ``moveit`` or ``legacy``; ``spheres``: ``fitted`` (conservative)
        or ``urdf`` (the spherized URDF's); ``exact``: confirm what the spheres call
        colliding on the meshes (default: for ``moveit``)."""
        self.description = description
        self.model = _model(description, spheres)
        self.exact = (description != "legacy") if exact is None else exact
        self.lower = self.model.lower.copy()
        self.upper = self.model.upper.copy()
        self.bounds = np.stack([self.lower, self.upper])
        self.goal_tolerance = goal_tolerance
        self.resolution = resolution

    def bind(
        self, obstacles: Sequence[Obstacle] | Scene3D, self_collision: bool = True
    ) -> PandaChecker:
        scene = obstacles if isinstance(obstacles, Scene3D) else Scene3D.from_obstacles(obstacles)
        fast = PandaChecker(self.model, scene, 0.0, self.resolution, self_collision)
        if not self.exact:
            return fast
        if isinstance(obstacles, Scene3D):
            raise ValueError("the exact check needs the obstacles, not a packed scene")
        from cdmp.robots.meshes import MeshCollision

        return ConfirmedChecker(fast, MeshCollision(self.model.description, obstacles))

    @property
    def model_id(self) -> str:
        """What this robot's collision model is, as datasets and checkpoints record it:
        ``description/spheres[+exact]:fingerprint``."""
        exact = "+exact" if self.exact else ""
        return f"{self.description}/{self.model.sphere_kind}{exact}:{self.model.fingerprint()}"

    @property
    def timing_limits(self):
        """Franka's specification (``assets/robots/panda/joint-limits.json``): velocity (no
        more than the description's URDF allows; MoveIt's URDF gives 10 % more than Franka,
        MoveIt's own joint_limits.yaml Franka's), acceleration and jerk."""
        from cdmp.robots.timing import TimingLimits

        spec = _joint_limits()
        v = np.minimum(self.model.description.velocity, spec["velocity"])
        return TimingLimits(
            v, np.array(spec["acceleration"]), np.array(spec["jerk"]),
            f"Franka's specification, velocity within the {self.description} URDF's",
        )  # fmt: skip

    def within_limits(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64).reshape(-1, self.model.dof)
        return np.all((q >= self.lower) & (q <= self.upper), axis=1)

    def goal_error(self, q: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Largest joint error (rad)."""
        return np.abs(np.asarray(q, float).reshape(-1, self.model.dof) - goal).max(axis=1)
