"""``cascade`` and ``cascade-norepair`` as planners for ``cdmp plan`` and ``cdmp bench``."""

from __future__ import annotations

import numpy as np
import torch

from cdmp.cascade.guidance import observed_guide
from cdmp.cascade.model import Cascade
from cdmp.cascade.observe import TruthChecker, observe, observed_checker, violations
from cdmp.cascade.repair import repair, replan
from cdmp.data.hierarchy import densify
from cdmp.evaluation.metrics import path_length
from cdmp.planners import PlannerOptions


def bundled_checkpoint(robot: str, method: str = "cascade") -> str:
    """The checkpoint shipped in the package for ``robot`` and ``method``."""
    from importlib import resources

    from cdmp.io import InputError

    path = resources.files("cdmp") / "assets" / "checkpoints" / f"{robot}-{method}"
    if not path.is_dir():
        raise InputError(
            None,
            f"no bundled {method} checkpoint for robot {robot!r}; pass "
            f"--checkpoint RUN (see `cdmp train --method {method}`)",
            field="--checkpoint",
        )
    return str(path)


class CascadePlanner:
    """Samples ``candidates`` cascaded plans in one batch, keeps the one with the fewest
    violations under the observation check (then the shortest), and repairs it."""

    def __init__(
        self,
        name: str,
        options: PlannerOptions,
        do_repair: bool = True,
        candidates: int | None = None,
        sample_steps: int | None = None,
        check: str = "observed",
        guide=None,
        repair_rounds: int | None = None,
        replan_rounds: int | None = None,
        family: str = "cascade",
        top_candidates: int | None = None,
        attempts: int | None = None,
        fallback: bool = False,
    ):
        from cdmp.training.loop import pick_device

        self.name = name
        self.family = family  # which checkpoint it loads: cascade, diffuser, hdiffuser
        self.options = options
        self.do_repair = do_repair
        self.device = pick_device(options.device)
        self._cascades: dict[str, Cascade] = {}
        self.candidates = candidates
        self.top_candidates = top_candidates
        self.sample_steps = sample_steps
        if check not in ("observed", "truth"):
            raise ValueError(f"collision check must be 'observed' or 'truth', got {check!r}")
        self.check = check
        self.repair_rounds = repair_rounds
        self.replan_rounds = replan_rounds
        self.attempts = attempts
        self.fallback = fallback  # classical re-planning of what is left invalid
        self.guide = guide  # optional factory(problem, cascade) -> guide fn (top level only)

    def cascade_for(self, robot_name: str) -> Cascade:
        path = self.options.checkpoint_for(self.name, self.family) or bundled_checkpoint(
            robot_name, self.family
        )
        if path not in self._cascades:
            c = Cascade.load(path, self.device)
            if self.sample_steps:
                c.cfg.sample_steps = self.sample_steps
            self._cascades[path] = c
        return self._cascades[path]

    @staticmethod
    def _clip(traj: np.ndarray, robot) -> np.ndarray:
        """Project states onto the robot's known limits (the workspace box, shrunk by the
        disk's radius): the network places states near a boundary only approximately."""
        m = float(getattr(robot, "radius", 0.0)) + 1e-6
        return np.clip(traj, robot.lower + m, robot.upper - m)

    def plan(self, problem, robot, rng: np.random.Generator):
        from cdmp.types import PlanResult

        c = self.cascade_for(robot.name)
        gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
        obs = observe(problem, robot, c.cfg, rng)
        feats = c.encode(torch.as_tensor(obs)[None])
        dev = c.device
        s = c.norm(torch.as_tensor(problem.start, dtype=torch.float32, device=dev))[None]
        g = c.norm(torch.as_tensor(problem.goal, dtype=torch.float32, device=dev))[None]
        n = self.candidates or c.cfg.candidates
        radius = float(getattr(robot, "radius", 0.0))
        guide = self.guide(problem, c, radius, gen) if self.guide else None
        w = self.options.observed_guidance
        w = c.cfg.observed_guidance if w is None else w
        if guide is None and c.cfg.obs == "image" and w > 0:
            guide = observed_guide(obs, c, radius, c.cfg.guidance_clearance, w)
        if self.check == "truth":
            checker = TruthChecker(robot, problem)
        else:
            checker = observed_checker(obs, robot, c.cfg)

        def screen(coarse: torch.Tensor) -> np.ndarray:
            # violations of each top-level plan, linearly densified to the dense resolution
            r = c.cfg.T // (coarse.shape[1] - 1)
            lin = c.denorm(densify(coarse, r)).cpu().numpy().astype(np.float64)
            return np.array([violations(checker, t).sum() + 1e-3 * path_length(t) for t in lin])

        top_n = self.top_candidates or c.cfg.top_candidates
        if c.cfg.levels == 1:  # a single full-horizon model: nothing cheap to screen
            top_n = None
        # without repair the planner is the paper's one-shot ablation: a single draw
        attempts = max(1, self.attempts or c.cfg.attempts) if self.do_repair else 1
        best_traj, best_info = None, None
        for attempt in range(attempts):
            traj, info = self._draw(
                c, feats, s, g, n, gen, guide, top_n, screen, checker, robot, problem
            )
            info["attempts"] = attempt + 1
            if best_info is None or info["remaining"] < best_info["remaining"]:
                best_traj, best_info = traj, info
            if best_info["remaining"] == 0:
                break
        if self.fallback and best_info["remaining"] > 0:
            best_traj, best_info["fallback"] = seeded_fallback(
                best_traj, checker, robot, self.options.time_limit
            )
        return PlanResult(best_traj, info=best_info)

    def _draw(self, c, feats, s, g, n, gen, guide, top_n, screen, checker, robot, problem):
        """One batch of candidates, the best of them repaired: ``(trajectory (H, D), info)``;
        ``info["remaining"]`` counts the violations left under the planner's check."""
        x = c.plan_normalised(feats, s, g, n, gen, guide, top_n=top_n, screen=screen)
        cands = self._clip(c.denorm(x).detach().cpu().numpy().astype(np.float64), robot)
        cands[:, 0], cands[:, -1] = problem.start, problem.goal
        scores = [(int(violations(checker, t).sum()), path_length(t)) for t in cands]
        best = min(range(n), key=lambda i: scores[i])
        traj = cands[best]
        info = {"candidates": n, "violations": scores[best][0]}

        def settle(t: np.ndarray) -> np.ndarray:
            # repaired states are projected onto the limits too, and the plan re-counted
            t = self._clip(t, robot)
            t[0], t[-1] = problem.start, problem.goal
            info["violations_after"] = int(violations(checker, t).sum())
            return t

        if self.do_repair and scores[best][0] > 0:
            traj, rinfo = repair(
                c,
                traj,
                checker,
                feats[1],
                gen,
                c.cfg.repair_samples,
                self.repair_rounds or c.cfg.repair_rounds,
            )
            info.update(rinfo)
            traj = settle(traj)
            rounds = c.cfg.replan_rounds if self.replan_rounds is None else self.replan_rounds
            h1, dense = c.cfg.horizon(1), c.cfg.T + 1
            for r in range(rounds if c.cfg.levels > 1 else 0):
                if info["violations_after"] == 0:
                    break
                width = min(dense, (r + 2) * (h1 - 1) + 1)  # 2, 3, ... lowest-level spans
                traj, pinfo = replan(c, traj, checker, feats, gen, width, n, top_n, screen)
                traj = settle(traj)
                info["replanned"] = info.get("replanned", 0) + pinfo["replanned"]
        info["remaining"] = info.get("violations_after", info["violations"])
        return traj, info


def seeded_fallback(
    traj: np.ndarray, checker, robot, time_limit: float
) -> tuple[np.ndarray | None, str]:
    """Classical re-planning seeded by a learned plan ``traj (H, D)``: each run of states left
    invalid under ``checker`` is re-planned by RRT-Connect (shortcut, smoothed) between the
    valid states around it and resampled to the same number of states (a tenth of the budget
    each); when a local plan fails, one RRT-Connect plan from start to goal replaces the
    whole. Every result is validated against ``checker`` (what the robot observes).
    -> ``(trajectory or None, how)``: ``"segments"``, ``"whole"`` or ``"failed"``."""
    import time

    from cdmp.cascade.repair import repair_windows
    from cdmp.experts.ompl_planner import ExpertConfig, OMPLExpert
    from cdmp.robots.base import path_valid

    t_end = time.perf_counter() + time_limit
    out = traj.copy()
    ok = True
    for a, b in repair_windows(violations(checker, traj), min_len=2):
        # a local problem may have no solution (an anchor in a dead end): spend little on it
        left = min(t_end - time.perf_counter(), 0.1 * time_limit)
        expert = OMPLExpert(robot, ExpertConfig("rrt-connect", max(left, 1e-3), n_states=b - a + 1))
        seg, _ = expert.plan_checked(checker, out[a], out[b]) if left > 0 else (None, {})
        if seg is None:
            ok = False
            break
        out[a : b + 1] = seg
    if ok and path_valid(checker, out):
        return out, "segments"
    left = t_end - time.perf_counter()
    if left > 0:
        expert = OMPLExpert(robot, ExpertConfig("rrt-connect", left, n_states=len(traj)))
        whole, _ = expert.plan_checked(checker, traj[0], traj[-1])
        if whole is not None:
            return whole, "whole"
    return traj, "failed"
