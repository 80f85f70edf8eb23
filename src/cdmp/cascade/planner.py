"""The learned diffusion planners (``cascade`` and its variants, ``diffuser``,
``hdiffuser``, ``edmp``) for ``cdmp plan`` and ``cdmp bench``: one sampler, many variants."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from cdmp.cascade.guidance import guide_factory, observed_cloud_guide, observed_guide
from cdmp.cascade.model import Cascade
from cdmp.cascade.refine import RefineConfig, clearance_descent, field_for, refine
from cdmp.cascade.repair import repair, replan
from cdmp.data.hierarchy import densify
from cdmp.learned.frame import frame_for, into_frame, plan_back
from cdmp.learned.observe import (
    TruthChecker,
    check_cover,
    check_points_normals,
    observe,
    observed_checker,
    violations,
    violations_many,
)
from cdmp.planning import Deadline, PlannerOptions, checkpoint_path
from cdmp.types import PlanRecord, PlanResult, Problem, path_length, path_lengths


@dataclass(frozen=True)
class CascadeVariant:
    """What makes one learned diffusion planner differ from another (sampling settings are
    the checkpoint's, see :class:`~cdmp.cascade.model.SamplingConfig`).

    ``family``: the checkpoint it loads (``cascade``, ``diffuser``, ``hdiffuser``);
    ``repair``: repair, re-plan and redraw while the plan fails its check (without: the
    paper's one-shot ablation, a single draw); ``check``: what it checks against, None for
    the options' ``collision_check``; ``guidance``: a top-level guide (``gt``, ``noisy``,
    ``edmp``), None for the options' (cascade family only); ``fallback``: classical
    re-planning of what is left invalid; ``refine``: every candidate optimised against the
    observation's distance field before the best is chosen (:mod:`cdmp.cascade.refine`);
    ``refine_valid``: refine them also when one already passes the check (for its path; off:
    refinement only where it is needed to pass, for speed); ``shortcut``: the plan that
    passes, shortened by OMPL's shortcutting against the same check while time is left (kept
    only if it passes that check)."""

    family: str = "cascade"
    repair: bool = True
    check: str | None = None
    guidance: str | None = None
    fallback: bool = False
    refine: bool = False
    refine_valid: bool = True
    shortcut: bool = False


class CascadePlanner:
    """Samples ``candidates`` cascaded plans in one batch, keeps the one with the fewest
    violations under the observation check (then the shortest), and repairs it."""

    def __init__(self, name: str, variant: CascadeVariant, options: PlannerOptions):
        from cdmp.training.loop import pick_device

        self.name = name
        self.variant = variant
        self.options = options
        self.device = pick_device(options.device)
        self.check = variant.check or options.collision_check
        if self.check not in ("observed", "truth"):
            raise ValueError(f"collision check must be 'observed' or 'truth', got {self.check!r}")
        kind = variant.guidance or (options.guidance if variant.family == "cascade" else None)
        self.unguided = kind == "none"
        # factory(problem, cascade, r, gen)
        self.guide = guide_factory(kind) if kind and not self.unguided else None
        self._cascades: dict[str, Cascade] = {}
        self._field_s = 0.0  # what the last distance field took to make (refinement's budget)
        self.warm_up_record: PlanRecord | None = None  # what ``prepare``'s made-up plan ran

    def cascade_for(self, robot_name: str) -> Cascade:
        """The checkpoint's cascade with the options' sampling overrides applied (once)."""
        v = self.variant
        path = checkpoint_path(self.options, robot_name, v.family, self.name, v.family)
        if path not in self._cascades:
            c = Cascade.load(path, self.device)
            self._cascades[path] = c.with_sampling(c.sampling.override(self._overrides(c)))
        return self._cascades[path]

    def prepare(self, robot) -> None:
        """Load the checkpoint for ``robot`` and refuse one made with another robot model."""
        from cdmp.robots import check_model

        c = self.cascade_for(robot.name)
        v = self.variant
        src = checkpoint_path(self.options, robot.name, v.family, self.name, v.family)
        check_model(c.cfg.robot_params.get("model"), robot, src, "checkpoint")
        self._frame(c, robot)  # a workspace it cannot map is refused here
        if self.guide is not None and c.cfg.state_dim != 2:
            kind = self.variant.guidance or self.options.guidance
            raise ValueError(
                f"{self.name}: the {kind!r} guide moves 2D states against 2D obstacles; "
                f"{robot.name} plans in {c.cfg.state_dim} dimensions (its cascade runs "
                "unguided: planner cascade, or cascade-opt for refinement against what it sees)"
            )
        self._warm_up(robot, src)

    def _warm_up(self, robot, path) -> None:
        """One plan of a made-up problem (:func:`warm_up_problem`), with no time budget, by a
        sibling planner that samples a single candidate with one denoising step per level
        (so that its draws fail and every step runs: repair, re-planning, the fallback; a
        model trained well enough solves the problem with its own steps; refinement, in a
        planner that refines, runs two steps whether the draw passes or not),
        thrown away: what a process's first plan compiles or loads (numba's kernels, torch's
        first calls, the optimiser's imports, the refinement's field) is paid here, once,
        not out of the first real problem's budget (measured: 2.7-3.3 s for the first 2D
        plan of a process, 0.07 s for the next; 1.3 s for the first refinement, which
        imports ``torch._dynamo``). Its record is kept in ``warm_up_record``."""
        import dataclasses

        problem = warm_up_problem(robot)
        if problem is None:
            return
        few = {"candidates": 1, "top_candidates": 1, "quick_top_candidates": 0, "attempts": 1,
               "sample_steps": 1, "lower_steps": 1}  # fmt: skip
        variant = self.variant
        if variant.refine:  # refinement runs even where the draw passes: a few steps of it
            few["refine_valid_steps"] = 2
            variant = dataclasses.replace(variant, refine_valid=True)
        options = dataclasses.replace(
            self.options, time_limit=math.inf, sampling={**self.options.sampling, **few}
        )
        sibling = CascadePlanner(self.name, variant, options)
        # the loaded levels (at ``path``) shared, not read again: this planner's sampling,
        # and the few
        c = self._cascades[path]
        sibling._cascades[path] = c.with_sampling(c.sampling.override(few))
        self.warm_up_record = sibling.plan(problem, robot, np.random.default_rng(0)).record
        if c.cfg.obs == "image" and self.variant.fallback:  # the fallback's grid search
            from cdmp.learned import grid2d

            grid2d.warm_up()

    @staticmethod
    def _frame(c: Cascade, robot):
        """The map of a 2D problem's units into the cascade's training frame (None: same)."""
        radius = float(c.cfg.robot_params.get("radius", 0.03))
        return frame_for(robot, c.cfg.lower, c.cfg.upper, radius)

    def _overrides(self, c: Cascade) -> dict:
        names = set(c.sampling.field_names())
        return {k: v for k, v in self.options.sampling.items() if k in names}

    @staticmethod
    def _clip(traj: np.ndarray, robot) -> np.ndarray:
        """Project states onto the robot's known limits (the workspace box, shrunk by the
        disk's radius): the network places states near a boundary only approximately."""
        m = float(getattr(robot, "radius", 0.0)) + 1e-6
        return np.clip(traj, robot.lower + m, robot.upper - m)

    def plan(self, problem, robot, rng: np.random.Generator) -> PlanResult:
        rec = PlanRecord()
        loaded = len(self._cascades)
        with rec.stage("load"):  # the checkpoint, on the first plan only
            c = self.cascade_for(robot.name)
        if len(self._cascades) == loaded:
            del rec.stages["load"]
        deadline = Deadline(self.options.time_limit)  # the budget starts after any load
        # with a fallback, the learned steps leave it a share of the budget: it is what
        # solves what they could not (and RRT-Connect needs milliseconds where they need
        # hundreds)
        share = FALLBACK_SHARE if self.variant.fallback else 0.0
        learned = Deadline(self.options.time_limit * (1 - share))
        frame = self._frame(c, robot)
        if frame is not None:  # planned in the training frame, the plan mapped back
            original = problem
            problem, robot = into_frame(problem, robot, frame, c.cfg.lower, c.cfg.upper)
            rec.detail["frame_scale"] = frame.scale
        sp = c.sampling
        rec.candidates = sp.candidates
        gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
        with rec.stage("observe"):
            obs = observe(problem, robot, c.cfg, rng)
        with rec.stage("encode"):
            feats = c.encode(torch.as_tensor(obs)[None])
            dev = c.device
            s = c.norm(torch.as_tensor(problem.start, dtype=torch.float32, device=dev))[None]
            g = c.norm(torch.as_tensor(problem.goal, dtype=torch.float32, device=dev))[None]
        radius = float(getattr(robot, "radius", 0.0))
        with rec.stage("observe"):
            guide = self.guide(problem, c, radius, gen) if self.guide else None
            observed = sp.observed_guidance > 0 and not self.unguided
            if guide is None and observed and c.cfg.obs == "image":
                guide = observed_guide(obs, c, radius, sp.guidance_clearance, sp.observed_guidance)
            elif guide is None and observed:  # a point cloud: the spheres against its points
                guide = observed_cloud_guide(
                    field_for(obs, robot, c.cfg), c, robot, sp.guidance_clearance,
                    sp.observed_guidance,
                )  # fmt: skip
        with rec.stage("check"):
            seen = normals = None  # a point cloud model's check (and refinement) looks itself
            if c.cfg.obs != "image" and (self.check != "truth" or self.variant.refine):
                seen, normals = check_points_normals(obs, problem, sp.check_spacing)
            if self.check == "truth":
                checker = TruthChecker(robot, problem)
            else:
                cover = (check_cover(problem, sp.check_spacing, seen) if seen is not None
                         else None)  # fmt: skip
                checker = observed_checker(obs, robot, c.cfg, sp.check_margin, problem,
                                           sp.check_image, seen, cover,
                                           normals if sp.check_mesh else None,
                                           sp.search_spheres)  # fmt: skip
            for ch in (checker, getattr(checker, "search", None)):
                if hasattr(ch, "time_left"):  # a certificate that stops at the budget
                    ch.time_left = deadline.left
        field = None
        if self.variant.refine or (sp.repair_away and self.variant.repair):
            # the observation's distance field, made when first needed
            made: list = []

            def field():
                if not made:
                    t0 = time.perf_counter()
                    with rec.stage("observe"):
                        made.append(field_for(obs if seen is None else seen, robot, c.cfg,
                                               sp.refine_signed))  # fmt: skip
                    self._field_s = time.perf_counter() - t0
                return made[0]

        ranker = checker.for_screening() if hasattr(checker, "for_screening") else checker

        def screen(coarse: torch.Tensor) -> np.ndarray:
            # violations of each top-level plan, linearly densified to the dense resolution
            r = c.cfg.T // (coarse.shape[1] - 1)
            lin = c.denorm(densify(coarse, r)).cpu().numpy().astype(np.float64)
            return violations_many(ranker, lin).sum(axis=1) + 1e-3 * path_lengths(lin)

        # a single full-horizon model has nothing cheap to screen
        top_n = sp.top_candidates if c.cfg.levels > 1 else None
        attempts = sp.attempts if self.variant.repair else 1
        # a quick draw first (fewer top-level plans, nothing repaired): it settles the easy
        # problems; the draws as set come after it only when none of its candidates passes
        quick = sp.quick_top_candidates
        quick = quick if self.variant.repair and top_n and 0 < quick < top_n else 0
        # (an exact symmetry on a square frame only; not with a planner's own guide: it
        # guides in the map as drawn)
        span = np.subtract(c.cfg.upper, c.cfg.lower)
        views = (sp.attempt_views and c.cfg.obs == "image" and c.cfg.state_dim == 2
                 and bool(np.isclose(span[0], span[-1])) and self.guide is None)  # fmt: skip
        best_traj, best = None, None
        rec.attempts = 0
        for attempt in range(attempts + (quick > 0)):
            if attempt > 0 and learned.passed():
                rec.out_of_time = rec.out_of_time or "attempts"
                break
            first = quick > 0 and attempt == 0
            # the first draw (and the quick one) in the map as drawn, each later one in
            # another symmetry of the frame
            k = attempt - (quick > 0)
            view = None
            if views and k > 0:
                with rec.stage("encode"):
                    view = self._view(c, obs, s, g, VIEW_ORDER[k % len(VIEW_ORDER)], radius)
            traj, draw = self._draw(c, feats, s, g, gen, guide, quick if first else top_n,
                                    screen, checker, robot, problem, rec, learned, field,
                                    mend=not first, view=view)  # fmt: skip
            if best is None or draw.violations_after < best.violations_after:
                best_traj, best = traj, draw
            rec.out_of_time = rec.out_of_time or draw.out_of_time  # the first step cut
            rec.attempts = attempt + 1
            if best.violations_after == 0:
                break
        if quick:
            rec.detail["quick_draw"] = (
                "passed" if rec.attempts == 1 and best.violations_after == 0 else "failed"
            )
        for k in ("violations", "violations_after", "repair_rounds", "repaired_windows",
                  "replanned_windows", "replaced_windows"):  # fmt: skip
            setattr(rec, k, getattr(best, k))
        if self.variant.fallback and rec.violations_after > 0:
            if deadline.passed():
                rec.out_of_time = rec.out_of_time or "fallback"
            else:
                with rec.stage("fallback"):
                    best_traj, rec.fallback = seeded_fallback(
                        best_traj, checker, robot, deadline.left(), rec.detail,
                        sp.fallback_looks, sp.fallback_planner,
                    )  # fmt: skip
        passed = rec.violations_after == 0 or rec.fallback == "segments"
        if self.variant.shortcut and passed and not deadline.passed():
            with rec.stage("shortcut"):
                short = shorten_plan(best_traj, checker, robot)
            if short is not None:
                best_traj = short
                rec.detail["shortcut"] = True
        if frame is not None:
            best_traj = plan_back(frame, best_traj, original)
        return PlanResult(best_traj, record=rec)

    def _view(self, c: Cascade, obs: np.ndarray, s, g, element: int, radius: float) -> tuple:
        """The network's inputs for a draw in symmetry ``element`` of the square frame
        (:data:`cdmp.learned.symmetry.D4`): ``(element tensor (1,), features, start, goal,
        guide)``, the image turned or mirrored (its pixels permuted), start and goal alike,
        and the observed guidance made on that image."""
        from cdmp.learned.symmetry import apply_images, apply_states

        el = torch.tensor([element])
        img = apply_images(torch.as_tensor(obs)[None], el)
        feats = c.encode(img)
        sv = apply_states(s, el.to(s.device))
        gv = apply_states(g, el.to(g.device))
        sp = c.sampling
        guide = None
        if sp.observed_guidance > 0 and not self.unguided:
            guide = observed_guide(img[0].numpy(), c, radius, sp.guidance_clearance,
                                   sp.observed_guidance)  # fmt: skip
        return el, feats, sv, gv, guide

    @staticmethod
    def _certify(checker, cands: np.ndarray, scores: list) -> tuple[int, list]:
        """The best of ``cands (n, H, D)`` under ``checker`` itself, given ``scores`` (their
        (violations, length) under its sampled form): certified in the sampled ranking's
        order until one passes, or until no candidate left can beat the best so far (a motion
        that passes certification passes sampling, so the sampled count is a lower bound).
        -> ``(index, scores with the certified counts of those certified)``."""
        scores = list(scores)
        best = None
        for i in sorted(range(len(cands)), key=lambda i: scores[i]):
            if best is not None and scores[i][0] >= scores[best][0]:
                break
            scores[i] = (int(violations(checker, cands[i]).sum()), scores[i][1])
            if best is None or scores[i] < scores[best]:
                best = i
            if scores[best][0] == 0:
                break
        return best, scores

    def _draw(
        self, c, feats, s, g, gen, guide, top_n, screen, checker, robot, problem, rec, deadline,
        field=None, mend=True, view=None,
    ):  # fmt: skip
        """One batch of candidates (refined against ``field()`` when given), the best of them
        repaired (unless ``mend`` is false, or the planner's variant repairs nothing):
        ``(trajectory (H, D), what this draw did)``; its ``violations_after``
        counts the violations left under the planner's check, its ``out_of_time`` the step
        the deadline cut. Stage times go to ``rec``. ``view`` (:meth:`_view`'s): the plans
        drawn in that symmetry of the frame and turned back (repair and re-planning in the
        map as drawn)."""
        sp = c.sampling
        n = sp.candidates
        if view is None:
            x = c.plan_normalised(feats, s, g, n, gen, guide, top_n=top_n, screen=screen,
                                  record=rec)  # fmt: skip
        else:
            from cdmp.learned.symmetry import undo_states

            el, fv, sv, gv, guide_v = view

            def screen_v(coarse: torch.Tensor) -> np.ndarray:  # screened in the map as drawn
                return screen(undo_states(coarse, el.expand(len(coarse)).to(coarse.device)))

            x = c.plan_normalised(fv, sv, gv, n, gen, guide_v, top_n=top_n, screen=screen_v,
                                  record=rec)  # fmt: skip
            x = undo_states(x, el.expand(len(x)).to(x.device))
        # a check that certifies motions ranks the candidates by its sampled form (several
        # times cheaper; the robot's own collisions at the plans' states, where it can) and
        # certifies only those it picks (below)
        certifies = hasattr(checker, "for_search") and not checker.sampled
        rank = checker if not certifies else getattr(checker, "for_ranking", checker.for_search)()
        with rec.stage("check"):
            cands = self._clip(c.denorm(x).detach().cpu().numpy().astype(np.float64), robot)
            cands[:, 0], cands[:, -1] = problem.start, problem.goal
            counts = violations_many(rank, cands).sum(axis=1)
        cut = None
        # refinement, unless only wanted to pass and a candidate passes already, or the
        # checkpoint says its fallback does more with the time
        wanted = (self.variant.refine and field is not None
                  and (not (counts == 0).any()
                       or (self.variant.refine_valid and sp.refine_valid_steps))
                  and (sp.fallback_refine or not self.variant.fallback))  # fmt: skip
        # with a fallback to leave time for, refinement is tried only when what is left can
        # hold the field (as long as it took last time) and some steps; each time it is not,
        # that estimate shrinks, so a slow first field (a cold start) is measured again
        if wanted and self.variant.fallback and deadline.left() < REFINE_NEEDS * self._field_s:
            wanted, cut = False, "refine"
            self._field_s *= 0.8
        if wanted and deadline.passed():
            cut = "refine"
        elif wanted:
            f = field()  # counted under "observe"
            with rec.stage("refine"):  # as many steps as the deadline leaves
                passing = bool((counts == 0).any())  # refined for its path only
                rcfg = RefineConfig(
                    iterations=sp.refine_valid_steps if passing else sp.refine_steps,
                    lr=sp.refine_lr, step_out=sp.refine_step_out, respace=sp.refine_respace,
                )  # fmt: skip

                def passes(now: np.ndarray) -> bool:  # done once a candidate passes
                    now = self._clip(now, robot)
                    return bool((violations_many(rank, now).sum(axis=1) == 0).any())

                better = refine(cands, f, robot, rcfg, deadline.passed,
                                None if passing else passes)  # fmt: skip
                better = self._clip(better, robot)
                better[:, 0], better[:, -1] = problem.start, problem.goal
            if deadline.passed():
                cut = "refine"
            with rec.stage("check"):  # a refined candidate replaces its seed unless worse
                after = violations_many(rank, better).sum(axis=1)
                keep = after <= counts
                cands[keep], counts[keep] = better[keep], after[keep]
        with rec.stage("check"):
            scores = [(int(v), path_length(t)) for v, t in zip(counts, cands)]
            if certifies:
                best, scores = self._certify(checker, cands, scores)
            else:
                best = min(range(n), key=lambda i: scores[i])
        traj = cands[best]
        draw = PlanRecord(candidates=n, violations=scores[best][0], out_of_time=cut)
        draw.violations_after = draw.violations

        def settle(t: np.ndarray) -> np.ndarray:
            # repaired states are projected onto the limits too, and the plan re-counted
            t = self._clip(t, robot)
            t[0], t[-1] = problem.start, problem.goal
            draw.violations_after = int(violations(checker, t).sum())
            return t

        if not (mend and self.variant.repair and draw.violations > 0):
            return traj, draw
        if deadline.passed():
            draw.out_of_time = draw.out_of_time or "repair"
            return traj, draw
        if sp.repair_rounds > 0 and (sp.fallback_repair or not self.variant.fallback):
            away = None
            if sp.repair_away and field is not None:
                made_field = field()  # counted under "observe", not under "repair"

                def away(states: np.ndarray) -> np.ndarray:
                    return clearance_descent(states, made_field, robot)

            with rec.stage("repair"):
                traj, rinfo = repair(c, traj, checker, feats[1], gen, sp.repair_samples,
                                     sp.repair_rounds, away=away)  # fmt: skip
                draw.repair_rounds, draw.repaired_windows = rinfo["rounds"], rinfo["windows"]
                traj = settle(traj)
        rounds = sp.replan_rounds if c.cfg.levels > 1 else 0
        if rounds > 0 and draw.violations_after > 0:
            h1, dense = c.cfg.horizon(1), c.cfg.T + 1
            with rec.stage("replan"):
                for r in range(rounds):
                    if draw.violations_after == 0:
                        break
                    if deadline.passed():
                        draw.out_of_time = "replan"
                        break
                    width = min(dense, (r + 2) * (h1 - 1) + 1)  # 2, 3, ... lowest-level spans
                    traj, pinfo = replan(c, traj, checker, feats, gen, width, n, top_n, screen)
                    traj = settle(traj)
                    draw.replanned_windows += pinfo["replanned"]
                    draw.replaced_windows += pinfo["replaced"]
        return traj, draw


def warm_up_problem(robot) -> Problem | None:
    """A small problem that takes a learned planner through its steps: for a disk, a U in
    the middle of its workspace open towards the start (its first draws fail: refinement,
    repair, re-planning and the fallback run); for the Panda, a reach over a low table. None
    when the robot is neither, or the problem is not valid for it."""
    from cdmp.types import Box2D, Cuboid

    lo, hi = np.asarray(robot.lower, dtype=np.float64), np.asarray(robot.upper, dtype=np.float64)
    if robot.name == "disk2d":  # a U open towards the start: the way in is a dead end
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)

        def box(cx: float, cy: float, sx: float, sy: float) -> Box2D:
            return Box2D((float(mid[0] + cx * half[0]), float(mid[1] + cy * half[1])),
                         (float(sx * half[0]), float(sy * half[1])))  # fmt: skip

        trap = [box(0.3, 0.0, 0.05, 0.8), box(0.1, 0.4, 0.45, 0.05), box(0.1, -0.4, 0.45, 0.05)]
        start, goal = mid + half * np.array([-0.7, 0.0]), mid + half * np.array([0.7, 0.0])
        problem = Problem("warm-up", trap, start, goal)
    elif robot.name == "panda":
        from cdmp.robots.panda.kinematics import NEUTRAL

        table = Cuboid((0.6, 0.0, -0.06), (0.6, 1.0, 0.1))
        goal = np.clip(NEUTRAL + np.array([1.2, 0.4, 0.0, 0.6, 0.0, -0.3, 0.0]), lo, hi)
        problem = Problem("warm-up", [table], NEUTRAL.copy(), goal)
    else:
        return None
    if (
        not robot.bind(problem.obstacles)
        .states_valid(np.stack([problem.start, problem.goal]))
        .all()
    ):
        return None
    return problem


# with a fallback, refinement is tried when the time left is at least this times the last
# distance field's cost (on a 2-core CPU the Panda's field takes 0.15 s and 30 steps 0.35 s;
# a disk's field and steps 24 ms together)
REFINE_NEEDS = 2.0
# the frame's symmetries (cdmp.learned.symmetry.D4) that attempt_views draws in, in turn:
# the map as drawn, mirrored, turned half round, then the quarter turns
VIEW_ORDER = (0, 4, 2, 1, 3, 5, 6, 7)
FALLBACK_SHARE = 0.5  # of the time budget, kept for the classical fallback
FALLBACK_CAP_S = 60.0  # the fallback's budget when the planner has none (time_limit inf)


def shorten_plan(traj: np.ndarray, checker, robot) -> np.ndarray | None:
    """``traj (H, D)``, valid under ``checker``, shortened by OMPL's shortcutting against it
    (:meth:`~cdmp.experts.ompl_planner.OMPLExpert.shorten`), or None where that is no
    shorter or fails the check."""
    from cdmp.experts.ompl_planner import ExpertConfig, OMPLExpert

    return OMPLExpert(robot, ExpertConfig("rrt-connect")).shorten(checker, traj)


def seeded_fallback(
    traj: np.ndarray, checker, robot, time_limit: float, detail: dict | None = None,
    looks: int = 3, planner: str = "rrt-connect",
) -> tuple[np.ndarray | None, str]:  # fmt: skip
    """Classical re-planning seeded by a learned plan ``traj (H, D)``: each run of states left
    invalid under ``checker`` is re-planned by ``planner`` (an OMPL planner's name:
    :data:`~cdmp.experts.ompl_planner.PLANNERS`; RRT-Connect by default) between the valid
    states around it, a tenth of the budget each, and spliced in with as many states as it
    needs (at least the run's: its vertices kept, the rest on its straight motions); when a
    local plan fails, one plan from start to goal (shortcut, then spread over at
    least ``H`` states the same way) replaces the whole; for a disk's image check a grid
    search comes before that whole plan (:mod:`cdmp.learned.grid2d`: it finds a passage a
    pixel wider than the disk that the tree search leaves to luck, on finer looks at the
    scene where the image's margin closes it). Every plan is validated against ``checker``
    (what the robot observes) or, a grid search's, against the finer look it passes; the
    states added on a validated plan's straight motions lie on motions already certified.
    The result may have more than ``H`` states. ``detail`` (the plan's record's) gets what
    the grid search used; ``looks``: how many looks it may take (0: no grid search).
    -> ``(trajectory or None, how)``: ``"segments"``, ``"whole"`` or ``"failed"``."""
    import time

    from cdmp.cascade.repair import repair_windows
    from cdmp.experts.ompl_planner import ExpertConfig, OMPLExpert, resample_keep_vertices
    from cdmp.robots.base import path_valid

    t_end = time.perf_counter() + min(time_limit, FALLBACK_CAP_S)
    time_limit = min(time_limit, FALLBACK_CAP_S)
    # the robot's own longest edge, for whichever planner (as the rrt-connect baseline grows:
    # the Panda's 0.5 rad, 2.7x RRT-Connect's plans/s at OMPL's default range)
    reach = getattr(robot, "planner_range", None)

    def plan(a: np.ndarray, b: np.ndarray, budget: float, n: int) -> np.ndarray | None:
        # shortcut, not smoothed or resampled: each of those is one more certification of
        # the whole path (the bulk of a plan's time against the observed check)
        cfg = ExpertConfig(planner, budget, smooth=False, n_states=None, range=reach)
        out, _ = OMPLExpert(robot, cfg).plan_checked(checker, a, b)
        return None if out is None else resample_keep_vertices(out, max(n, len(out)))

    pieces, last, ok = [], 0, True
    for a, b in repair_windows(violations(checker, traj), min_len=2):
        # a local problem may have no solution (an anchor in a dead end): spend little on it
        left = min(t_end - time.perf_counter(), 0.1 * time_limit)
        seg = plan(traj[a], traj[b], left, b - a + 1) if left > 0 else None
        if seg is None:
            ok = False
            break
        pieces += [traj[last:a], seg]
        last = b + 1
    if ok:
        out = np.concatenate(pieces + [traj[last:]])
        if path_valid(checker, out):
            return out, "segments"
    if looks > 0 and hasattr(checker, "clearance"):  # a disk's image check: a grid search
        found = _grid_whole(checker, robot, traj, t_end, detail, looks)
        if found is not None:
            return found, "whole"
    left = t_end - time.perf_counter()
    if left > 0:
        whole = plan(traj[0], traj[-1], left, len(traj))
        if whole is not None:
            return whole, "whole"
    return traj, "failed"


def _grid_whole(
    checker, robot, traj: np.ndarray, t_end: float, detail: dict | None, looks: int
) -> np.ndarray | None:
    """The start-to-goal plan of :func:`cdmp.learned.grid2d.grid_fallback` (on the image check
    and its finer looks), shortcut against the look it passes and spread over at least
    ``H`` states (its corners cut first, :func:`~cdmp.learned.grid2d.pull_string`; OMPL's
    shortcut only while time is left); None where none is found in time.
    ``detail["fallback_look"]``: the image size of that look."""
    from cdmp.experts.ompl_planner import resample_keep_vertices
    from cdmp.learned.grid2d import grid_fallback, pull_string
    from cdmp.robots.base import path_valid

    path, look, size = grid_fallback(checker, traj[0], traj[-1], t_end, looks)
    if path is None:
        return None
    path = pull_string(path, look)
    if len(path) > 2 and time.perf_counter() < t_end:  # shorter still, while time is left
        short = shorten_plan(path, look, robot)
        path = path if short is None else short
    out = resample_keep_vertices(path, max(len(traj), len(path)))
    if out is None or not path_valid(look, out):
        return None
    if detail is not None:
        detail["fallback_look"] = size
    return out
