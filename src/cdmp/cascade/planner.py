"""``cascade`` and ``cascade-norepair`` as planners for ``cdmp plan`` and ``cdmp bench``."""

from __future__ import annotations

import numpy as np
import torch

from cdmp.cascade.model import Cascade
from cdmp.cascade.observe import ImageChecker, TruthChecker, observe_image, violations
from cdmp.cascade.repair import repair
from cdmp.data.hierarchy import densify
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
        family: str = "cascade",
        top_candidates: int | None = None,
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
        img = observe_image(problem, robot.bounds, c.cfg.image_size)
        feats = c.encode(torch.as_tensor(img)[None])
        dev = c.device
        s = c.norm(torch.as_tensor(problem.start, dtype=torch.float32, device=dev))[None]
        g = c.norm(torch.as_tensor(problem.goal, dtype=torch.float32, device=dev))[None]
        n = self.candidates or c.cfg.candidates
        radius = float(getattr(robot, "radius", 0.0))
        guide = self.guide(problem, c, radius, gen) if self.guide else None
        if self.check == "truth":
            checker = TruthChecker(robot, problem)
        else:
            checker = ImageChecker.from_image(img, robot.bounds, radius, c.cfg.check_margin)

        def screen(coarse: torch.Tensor) -> np.ndarray:
            # violations of each top-level plan, linearly densified to the dense resolution
            r = c.cfg.T // (coarse.shape[1] - 1)
            lin = c.denorm(densify(coarse, r)).cpu().numpy().astype(np.float64)
            return np.array([violations(checker, t).sum() + 1e-3 * _length(t) for t in lin])

        top_n = self.top_candidates or c.cfg.top_candidates
        if c.cfg.levels == 1:  # a single full-horizon model: nothing cheap to screen
            top_n = None
        x = c.plan_normalised(feats, s, g, n, gen, guide, top_n=top_n, screen=screen)
        cands = self._clip(c.denorm(x).detach().cpu().numpy().astype(np.float64), robot)
        cands[:, 0], cands[:, -1] = problem.start, problem.goal
        scores = [(int(violations(checker, t).sum()), _length(t)) for t in cands]
        best = min(range(n), key=lambda i: scores[i])
        traj = cands[best]
        info = {"candidates": n, "violations": scores[best][0]}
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
        return PlanResult(traj, info=info)


def _length(traj: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(traj, axis=0), axis=1).sum())
