"""Classical planners on OMPL, with cdmp's validity checker, and the expert's post-processing.

Every step after the planner (shortcutting, smoothing, resampling) is re-validated against
the true model (every state and every motion); a step that breaks validity is undone, and a
plan that is still invalid at the end is discarded, never returned.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from cdmp.robots.base import path_valid, scalar_fns
from cdmp.types import path_length

# Name -> OMPL geometric planner class name. Any other OMPL planner is reachable by its
# class name with the ``ompl:`` prefix (e.g. ``ompl:LBKPIECE1``).
PLANNERS = {
    "rrt-connect": "RRTConnect",
    "rrt": "RRT",
    "rrt-star": "RRTstar",
    "informed-rrt-star": "InformedRRTstar",
    "sorrt-star": "SORRTstar",
    "bit-star": "BITstar",
    "prm": "PRM",
    "prm-star": "PRMstar",
    "fmt": "FMT",
    "kpiece": "KPIECE1",
    "bkpiece": "BKPIECE1",
    "lbkpiece": "LBKPIECE1",
    "aorrtc": "AORRTC",
}


def is_planner_name(name) -> bool:
    """Whether ``name`` names an OMPL planner the way cdmp's settings do: a key of
    :data:`PLANNERS`, or ``ompl:`` and the name of a planner class of OMPL's geometric
    planners (OMPL is imported to ask, for such a name only)."""
    if not isinstance(name, str):
        return False
    if name in PLANNERS:
        return True
    cls = name.removeprefix("ompl:")
    if cls == name or not cls.isidentifier():
        return False
    ob, og, _ = _ompl()
    found = getattr(og, cls, None)
    return isinstance(found, type) and issubclass(found, ob.Planner)


# Planners that refine until their time budget ends (asymptotically optimal ones).
OPTIMIZING = {"RRTstar", "InformedRRTstar", "SORRTstar", "BITstar", "PRMstar", "AORRTC"}


# local plans for a motion the certificate rejects: searched with the sampled check and
# certified this many times before a search with the certified check (costly near contact)
MEND_TRIES = 3
# searches with the sampled check (each path certified, then mended) before one with the
# certified check
SAMPLED_ROUNDS = 2
HANG_GUARD_S = 120.0  # with an iteration budget: the clock only stops a hung planner


@dataclass(frozen=True)
class ExpertConfig:
    """How the OMPL expert plans and post-processes.

    Attributes:
        planner: a key of :data:`PLANNERS` or ``ompl:<ClassName>``.
        time_limit: planner budget in seconds (optimising planners use all of it).
        simplify: shortcut the path (OMPL's vertex reduction and shortcutting).
        smooth: B-spline smoothing (OMPL) after shortcutting.
        n_states: resample to this many states (``None``: keep the planner's states).
        clearance: plan for a robot inflated by this margin (units of the robot's geometry);
            the result is still validated against the true model. Ignored when the start or
            the goal lacks that clearance.
        simplify_time: seconds for the simplifier.
        spline: fit a smoothing spline to the resampled plan (the smoothest valid of a few
            strengths, ends kept exact); needs ``n_states``.
        range: the planner's range (longest edge), where it has one; None: OMPL's default.
        certify_last: post-process (smooth, resample, spline) against the true check's
            cheaper search test (sampled motions, where it has one) and certify only the
            final plan; where that is refused, post-process again certifying each step (the
            plan ``False`` gives, unless the first pass drew random shortcuts: a path found
            by the certified search). Every returned plan is certified either way.
    """

    planner: str = "rrt-connect"
    time_limit: float = 1.0
    simplify: bool = True
    smooth: bool = True
    n_states: int | None = 65
    clearance: float = 0.0
    simplify_time: float = 0.05
    # "hybrid" labels: after resampling, a smoothing spline per joint (the smoothest of a
    # few strengths that stays valid): lower jerk than the B-spline-smoothed polyline
    spline: bool = False
    # longest edge a tree-growing planner adds (C-space units); None: OMPL's own choice (a
    # fifth of the space's extent: ~2.6 rad for the Panda, whose long edges cost many checks)
    range: float | None = None
    # a work budget instead of the clock: the planner stops after this many iterations (its
    # termination checks), so the same seed gives the same plan on any machine under any
    # load (a guard of HANG_GUARD_S seconds stays). None: the wall-clock time_limit.
    iterations: int | None = None
    certify_last: bool = False

    def __post_init__(self):
        if not is_planner_name(self.planner):
            raise ValueError(
                f"unknown OMPL planner {self.planner!r}; known: "
                f"{', '.join(PLANNERS)} or ompl:<ClassName>"
            )
        if self.time_limit <= 0:
            raise ValueError("time_limit must be > 0")
        if self.iterations is not None and self.iterations < 1:
            raise ValueError("iterations must be >= 1")
        if self.n_states is not None and self.n_states < 2:
            raise ValueError("n_states must be >= 2")


_OMPL = None


def _ompl():
    """Import OMPL once, lazily (``import cdmp`` stays light), with its logging off."""
    global _OMPL
    if _OMPL is None:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou

        ou.setLogLevel(ou.LogLevel.LOG_NONE)
        _OMPL = (ob, og, ou)
    return _OMPL


def seed_ompl(seed: int) -> None:
    """Seed OMPL's process-wide RNG (only effective before OMPL first samples)."""
    _, _, ou = _ompl()
    try:
        ou.RNG.setSeed(int(seed) % (2**31 - 1) + 1)
    except Exception:  # already seeded in this process: OMPL refuses a second seed
        pass


def resample_uniform(path: np.ndarray, n: int) -> np.ndarray:
    """``path (M, D)`` -> ``(n, D)`` evenly spaced by arc length along the polyline."""
    path = np.asarray(path, dtype=np.float64)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(path[:1], n, axis=0)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, path[:, d]) for d in range(path.shape[1])], axis=1)


def resample_keep_vertices(path: np.ndarray, n: int) -> np.ndarray | None:
    """``path (M, D)`` -> ``(n, D)`` keeping every vertex exactly (so every motion stays on
    the validated polyline, and an end at a joint limit stays within it); points are spread
    over segments by length. ``None`` if ``M > n``."""
    path = np.asarray(path, dtype=np.float64)
    m = len(path)
    if m > n:
        return None
    if m == 1:
        return np.repeat(path, n, axis=0)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    extra = n - m
    # largest-remainder split of the extra points over segments, by length
    share = seg / seg.sum() * extra if seg.sum() > 0 else np.full(len(seg), extra / len(seg))
    k = np.floor(share).astype(int)
    rest = extra - k.sum()
    k[np.argsort(-(share - k))[:rest]] += 1
    out = [path[:1]]
    for i in range(m - 1):
        t = np.linspace(0, 1, k[i] + 2)[1:-1, None]
        out.append(path[i] + t * (path[i + 1] - path[i]))
        out.append(path[i + 1 : i + 2])  # the vertex itself (a + (b - a) may miss b by an ulp)
    return np.concatenate(out, axis=0)


def jerk(traj: np.ndarray) -> float:
    """Largest third difference of a plan ``(H, D)`` (per unit of the state index)."""
    return float(np.abs(np.diff(traj, n=3, axis=0)).max()) if len(traj) > 3 else 0.0


def smooth_spline(traj: np.ndarray, checker, lams=(1e-2, 1e-3, 1e-4, 1e-5)):
    """The smoothest valid of cubic smoothing splines of ``traj (H, D)`` per joint (over a
    uniform parameter), its ends kept exact by a linear correction -> ``(plan, lam)``;
    ``(traj, None)`` when none stays valid."""
    from scipy.interpolate import make_smoothing_spline

    t = np.linspace(0.0, 1.0, len(traj))
    for lam in lams:
        fit = np.stack(
            [make_smoothing_spline(t, traj[:, j], lam=lam)(t) for j in range(traj.shape[1])], 1
        )
        fit += (1 - t)[:, None] * (traj[0] - fit[0]) + t[:, None] * (traj[-1] - fit[-1])
        if path_valid(checker, fit):
            return fit, lam
    return traj, None


class OMPLExpert:
    """Plans one problem with an OMPL planner; returns a validated trajectory or ``None``."""

    def __init__(self, robot, config: ExpertConfig | None = None):
        self.robot = robot
        self.config = config or ExpertConfig()

    def _setup(self, checker, start, goal):
        ob, og, _ = _ompl()
        d = self.robot.dof
        space = ob.RealVectorStateSpace(d)
        b = ob.RealVectorBounds(d)
        for i in range(d):
            b.setLow(i, float(self.robot.lower[i]))
            b.setHigh(i, float(self.robot.upper[i]))
        space.setBounds(b)
        ss = og.SimpleSetup(space)
        state, motion = scalar_fns(checker, d)
        ss.setStateValidityChecker(state)
        si = ss.getSpaceInformation()

        class _Motion(ob.MotionValidator):
            # cdmp's own motion test (exact for disk2d), not OMPL's sampled one
            def checkMotion(self, s1, s2, *rest):  # noqa: N802 (OMPL's name)
                return bool(motion(s1, s2))

        mv = _Motion(si)
        si.setMotionValidator(mv)
        s, g = space.allocState(), space.allocState()
        for i in range(d):
            s[i] = float(start[i])
            g[i] = float(goal[i])
        ss.setStartAndGoalStates(s, g)
        name = self.config.planner
        cls = PLANNERS.get(name, name.removeprefix("ompl:"))
        if not hasattr(og, cls):
            raise ValueError(f"OMPL has no geometric planner {cls!r}")
        planner = getattr(og, cls)(si)
        if self.config.range is not None and hasattr(planner, "setRange"):
            planner.setRange(float(self.config.range))
        ss.setPlanner(planner)
        if cls in OPTIMIZING:
            ss.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
        return ss, si, mv

    @staticmethod
    def _solve(ss, cfg: ExpertConfig, info: dict):
        """One OMPL solve within ``cfg``'s time or iteration budget."""
        if cfg.iterations is None:
            return ss.solve(cfg.time_limit)
        ob, _, _ = _ompl()
        count = [0]
        hang = time.perf_counter() + HANG_GUARD_S

        def done() -> bool:
            count[0] += 1
            return count[0] > cfg.iterations or time.perf_counter() > hang

        status = ss.solve(ob.PlannerTerminationCondition(done))
        info["iterations"] = info.get("iterations", 0) + count[0]
        return status

    def _search(self, checker, start, goal, cfg, info: dict, what: str):
        """One OMPL search -> ``(setup, space information, OMPL path, states (M, D))`` (the
        path lives in the setup: keep both); the last two ``None`` (and ``info["error"]``
        set) when it finds no exact solution."""
        ss, si, _mv = self._setup(checker, start, goal)
        status = self._solve(ss, cfg, info)
        if not ss.haveExactSolutionPath():
            info["error"] = f"no exact solution ({status}){what}"
            return ss, si, None, None
        path = ss.getSolutionPath()
        return ss, si, path, self._states(path, self.robot.dof)

    def _find(self, truth, planning, search, start, goal, cfg, t0: float, info: dict,
              accept=None):  # fmt: skip
        """A path valid under ``truth``: ``(setup, space information, OMPL path, states
        (M, D), shortcut)``, or None (``info["error"]`` set). ``accept(si, states, shortcut)
        -> bool``, where given, stands in for ``path_valid(truth, states)`` on the search's
        path and its shortcut (not on a mended path). Searched with ``search`` (when
        it is cheaper than ``planning``: its path certified and each rejected motion mended),
        up to :data:`SAMPLED_ROUNDS` times, then with ``planning`` itself, within one budget.
        With ``cfg.simplify``, a path the cheaper check found is shortcut against it before
        it is certified, and the shortcut is certified first (fewer, shorter motions than
        the search's); the search's own path is certified only when that is refused.
        ``shortcut``: whether that was tried (the path then needs no other shortcut)."""
        _, og, _ = _ompl()
        if accept is None:

            def accept(si, states, shortcut) -> bool:
                return path_valid(truth, states)

        rounds = [search] * (SAMPLED_ROUNDS if search is not planning else 0) + [planning]
        for k, which in enumerate(rounds):
            left = cfg.time_limit - (time.perf_counter() - t0)
            if k > 0 and cfg.iterations is None and left <= 0:
                info["error"] = "planner path invalid under the true model"
                return None
            info["searches"] = k + 1
            what = " (true check)" if which is planning and k > 0 else ""
            ss, si, path, best = self._search(
                which, start, goal, replace(cfg, time_limit=max(left, 1e-6)), info, what
            )
            if best is None:
                return None
            spent = cfg.iterations is None and time.perf_counter() - t0 > cfg.time_limit
            if which is not planning and cfg.simplify and not spent:
                short = self._shortcut(og.PathSimplifier(si), path, self.robot.dof)
                if accept(si, short, True):
                    return ss, si, path, short, True
                path = self._path(si, best)  # the search's own path, as it was found
            shortcut = which is not planning and cfg.simplify and not spent
            if accept(si, best, shortcut):
                return ss, si, path, best, shortcut
            if which is not planning:
                mended = self._mend(planning, best, cfg, t0, info, search)
                if mended is not None and path_valid(truth, mended):
                    return ss, si, self._path(si, mended), mended, False
        info["error"] = "planner path invalid under the true model"
        return None

    def _mend(self, checker, path: np.ndarray, cfg, t0: float, info: dict,
              search=None) -> np.ndarray | None:  # fmt: skip
        """``path (M, D)`` with each motion ``checker`` rejects replaced by a local plan
        between its two states (within what is left of the budget): searched with the cheaper
        ``search`` checker and certified by ``checker`` (up to :data:`MEND_TRIES` times), then
        searched with ``checker`` itself; ``None`` when no plan can be made."""
        ok = checker.motions_valid(path[:-1], path[1:])
        out = [path[:1]]
        for i in range(len(path) - 1):
            if not ok[i]:
                piece = None
                tries = [search] * (MEND_TRIES if search is not None else 0) + [checker]
                for which in tries:
                    left = cfg.time_limit - (time.perf_counter() - t0)
                    if cfg.iterations is None and left <= 0:
                        return None
                    ss, _, _ = self._setup(which, path[i], path[i + 1])
                    share = left / 2 if which is checker else left / (2 * len(tries))
                    self._solve(ss, replace(cfg, time_limit=max(share, 1e-6)), info)
                    if not ss.haveExactSolutionPath():
                        continue
                    states = self._states(ss.getSolutionPath(), path.shape[1])
                    if which is checker or path_valid(checker, states):
                        piece = states
                        break
                if piece is None:
                    return None
                info["mended"] = info.get("mended", 0) + 1
                out.append(piece[1:-1])
            out.append(path[i + 1 : i + 2])
        return np.concatenate(out)

    @staticmethod
    def _path(si, states: np.ndarray):
        """An OMPL path through ``states (M, D)`` (for its simplifier)."""
        _, og, _ = _ompl()
        p = og.PathGeometric(si)
        space = si.getStateSpace()
        for q in states:
            st = space.allocState()
            for j, v in enumerate(q):
                st[j] = float(v)
            p.append(st)  # copied into the path (these bindings cannot free a state)
        return p

    @classmethod
    def _shortcut(cls, ps, path, d: int) -> np.ndarray:
        """OMPL's shortcutting of ``path`` in place (vertex reduction, partial shortcuts,
        vertex reduction: tested by ``ps``'s motion validator) -> its states ``(M, d)``."""
        ps.reduceVertices(path)
        ps.partialShortcutPath(path)
        ps.reduceVertices(path)
        return cls._states(path, d)

    @staticmethod
    def _states(path, d: int) -> np.ndarray:
        n = path.getStateCount()
        out = np.empty((n, d))
        for i in range(n):
            st = path.getState(i)
            for j in range(d):
                out[i, j] = st[j]
        return out

    def shorten(self, checker, traj: np.ndarray) -> np.ndarray | None:
        """A valid plan ``traj (H, D)`` shortened by OMPL's shortcutting (vertex reduction,
        partial shortcuts) against ``checker``'s cheaper search test where it has one, then
        certified by ``checker`` once -> the shorter plan, its vertices kept and at least
        ``H`` states spread over its straight motions; ``None`` where it is no shorter or
        fails the certification (the caller keeps ``traj``)."""
        _, og, _ = _ompl()
        traj = np.asarray(traj, dtype=np.float64)
        search = checker.for_search() if hasattr(checker, "for_search") else checker
        _, si, _ = self._setup(search, traj[0], traj[-1])
        short = self._shortcut(og.PathSimplifier(si), self._path(si, traj), traj.shape[1])
        short[0], short[-1] = traj[0], traj[-1]
        if path_length(short) >= path_length(traj) - 1e-9:
            return None
        if not path_valid(checker, short):
            return None
        return resample_keep_vertices(short, max(len(traj), len(short)))

    def plan(
        self, obstacles, start: np.ndarray, goal: np.ndarray, time_limit: float | None = None
    ) -> tuple[np.ndarray | None, dict]:
        """-> ``(trajectory (H, D) or None, info)``. ``H = n_states`` when that is set."""
        return self.plan_checked(self.robot.bind(obstacles), start, goal, time_limit)

    def plan_checked(
        self, truth, start: np.ndarray, goal: np.ndarray, time_limit: float | None = None
    ) -> tuple[np.ndarray | None, dict]:
        """:meth:`plan` against any :class:`~cdmp.robots.base.SceneChecker` ``truth`` (e.g.
        what the robot observes); every step is validated against it."""
        cfg = self.config
        if time_limit is not None:
            cfg = replace(cfg, time_limit=time_limit)
        t0 = time.perf_counter()
        start = np.asarray(start, dtype=np.float64)
        goal = np.asarray(goal, dtype=np.float64)
        info: dict = {"planner": cfg.planner}
        if not (truth.states_valid(start[None])[0] and truth.states_valid(goal[None])[0]):
            info["error"] = "start or goal invalid"
            return None, info
        planning = truth
        if cfg.clearance > 0 and hasattr(truth, "with_margin"):
            inflated = truth.with_margin(cfg.clearance)
            if inflated.states_valid(np.stack([start, goal])).all():
                planning = inflated
        # a checker with a cheaper motion test for the search (sampled, where the true one is
        # certified), when it has one; the motions of its path that the true check rejects
        # are planned again locally with the true check
        search = planning.for_search() if hasattr(planning, "for_search") else planning
        # under a time budget a search that ends early without a plan (its path rejected by
        # the true check, or no resampling of it valid: a narrow passage) is made again while
        # time is left; an iteration budget (expert data: no clock) gets one
        while True:
            best = self._plan_once(truth, planning, search, start, goal, cfg, t0, info)
            if best is not None or cfg.iterations is not None:
                break
            if time.perf_counter() - t0 >= cfg.time_limit:
                break
            info["retries"] = info.get("retries", 0) + 1
        if best is None:
            return None, info
        info.pop("error", None)
        info["total_time_s"] = time.perf_counter() - t0
        return best, info

    def _plan_once(self, truth, planning, search, start, goal, cfg, t0: float, info: dict):
        """One search and its post-processing (:meth:`plan_checked`) -> states or None
        (``info["error"]`` says why). With ``cfg.certify_last``, a found path is
        post-processed against the cheaper search test and the result certified; where
        that is refused, the found path itself is certified and post-processed as without."""
        accept, done = None, {}
        if cfg.certify_last and hasattr(truth, "for_search"):
            quick = truth.for_search()

            def accept(si, states, shortcut) -> bool:
                # each step against the sampled test, one certification at the end: the
                # steps' own certifications were three quarters of an expert plan's time
                sub: dict = {}
                out = self._post(quick, si, self._path(si, states), states.copy(), shortcut,
                                 start, goal, cfg, t0, sub)  # fmt: skip
                if out is not None and path_valid(truth, out):
                    info.update(sub)
                    done["plan"] = out
                    return True
                info["certify_last_refused"] = info.get("certify_last_refused", 0) + 1
                return path_valid(truth, states)

        found = self._find(truth, planning, search, start, goal, cfg, t0, info, accept)
        info["plan_time_s"] = time.perf_counter() - t0
        if found is None:
            return None
        if "plan" in done:
            return done["plan"]
        _, si, path, best, shortcut = found
        return self._post(truth, si, path, best, shortcut, start, goal, cfg, t0, info)

    def _post(self, truth, si, path, best, shortcut, start, goal, cfg, t0: float, info: dict):
        """Post-processing of a found plan ``best (M, D)`` (``path``: the same, as OMPL's,
        shortened in place), each step's result kept only where ``truth`` passes it ->
        states or None."""
        d = self.robot.dof
        _, og, _ = _ompl()
        ps = og.PathSimplifier(si)
        # past a time budget the path is returned as found (and resampled where asked)
        spent = cfg.iterations is None and time.perf_counter() - t0 > cfg.time_limit
        valid = [best]  # every version ``truth`` passed, the latest last
        if cfg.simplify and not spent and not shortcut:
            cand = self._shortcut(ps, path, d)
            if path_valid(truth, cand):
                best = cand
                valid.append(best)
        if cfg.smooth and not spent:
            ps.smoothBSpline(path, 3)
            cand = self._states(path, d)
            if path_valid(truth, cand):
                best = cand
                valid.append(best)
        if cfg.n_states is not None:
            # the latest version that resamples validly: a smoothed path of more vertices
            # than n_states keeps none of them, and its chords may graze where its own
            # motions did not; the version before it may still resample
            out = next((cand for v in reversed(valid)
                        for cand in (resample_uniform(v, cfg.n_states),
                                     resample_keep_vertices(v, cfg.n_states))
                        if cand is not None and path_valid(truth, cand)), None)  # fmt: skip
            if out is None:
                info["error"] = "no valid resampling to n_states"
                return None
            best = out
            if cfg.spline:
                best, info["spline_lam"] = smooth_spline(best, truth)
        checked = best.copy()
        best[0] = start
        best[-1] = goal
        # the last word: never return an invalid plan (every path above was validated; the
        # ends are checked again only where setting them changed the plan)
        if not np.array_equal(best, checked) and not path_valid(truth, best):
            info["error"] = "post-processed path invalid"
            return None
        return best
