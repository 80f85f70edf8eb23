"""CHOMP (Ratliff et al.): covariant gradient descent on a trajectory's smoothness plus an
obstacle cost over the robot's body, from a straight-line initialisation, for a fixed
number of iterations. Uses the true obstacle geometry (signed distance), as CHOMP does."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from cdmp.geometry.shapes2d import Scene2D
from cdmp.geometry.torch2d import sdf_torch
from cdmp.types import PlanRecord, PlanResult


@dataclass(frozen=True)
class CHOMPConfig:
    n_states: int = 65
    iterations: int = 150
    epsilon: float = 0.05  # obstacle cost is active within this clearance (workspace units)
    obstacle_weight: float = 10.0
    smooth_weight: float = 1.0
    step: float = 0.05  # 1 / eta: the update's step size in the metric A
    max_update: float = 0.05  # per-state step clip (workspace units): keeps CHOMP stable


def smoothness_matrix(n: int) -> np.ndarray:
    """A = K^T K for the interior ``n`` states (finite-difference velocity metric)."""
    k = np.zeros((n + 1, n))
    for i in range(n):
        k[i, i] = 1
        k[i + 1, i] = -1
    return k.T @ k


class CHOMPPlanner:
    """Disk robots; the body is the disk (centre and radius)."""

    name = "chomp"

    def __init__(self, cfg: CHOMPConfig | None = None):
        self.cfg = cfg or CHOMPConfig()
        n = self.cfg.n_states - 2
        a = smoothness_matrix(n)
        self.a = torch.tensor(a)
        self.a_inv = torch.tensor(np.linalg.inv(a))

    def cost(self, xi: torch.Tensor, start, goal, boxes, circles, radius) -> torch.Tensor:
        """Total cost of interior states ``xi (N, D)`` (differentiable)."""
        c = self.cfg
        full = torch.cat([start[None], xi, goal[None]])
        vel = full[1:] - full[:-1]
        smooth = 0.5 * (vel**2).sum() * (len(vel))
        d = sdf_torch(xi[None], boxes, circles)[0] - radius
        eps = c.epsilon
        obs = torch.where(
            d < 0,
            -d + eps / 2,
            torch.where(d < eps, (d - eps) ** 2 / (2 * eps), torch.zeros_like(d)),
        )
        speed = 0.5 * (vel[1:].norm(dim=-1) + vel[:-1].norm(dim=-1))  # arc-length weighting
        return c.smooth_weight * smooth + c.obstacle_weight * (obs * speed).sum() * len(vel)

    def optimize(self, obstacles, start, goal, radius: float) -> tuple[np.ndarray, list[float]]:
        """-> ``(trajectory (n_states, D), cost per iteration)``."""
        c = self.cfg
        scene = Scene2D.from_obstacles(obstacles)
        boxes = torch.tensor(scene.boxes)[None]
        circles = torch.tensor(scene.circles)[None]
        s = torch.tensor(np.asarray(start, float))
        g = torch.tensor(np.asarray(goal, float))
        line = s + torch.linspace(0, 1, c.n_states, dtype=torch.float64)[:, None] * (g - s)
        xi = line[1:-1].clone()
        history = []
        for _ in range(c.iterations):
            xi.requires_grad_(True)
            f = self.cost(xi, s, g, boxes, circles, radius)
            (grad,) = torch.autograd.grad(f, xi)
            history.append(float(f.detach()))
            with torch.no_grad():
                upd = c.step * (self.a_inv @ grad)  # covariant: the metric's inverse
                norm = upd.norm(dim=-1, keepdim=True).clamp(min=1e-12)
                upd = upd * torch.clamp(c.max_update / norm, max=1.0)
                xi = (xi - upd).detach()
        traj = torch.cat([s[None], xi, g[None]]).numpy()
        return traj, history

    def plan(self, problem, robot, rng):
        if robot.name != "disk2d":
            raise ValueError(f"chomp plans for the 2D disk (disk2d) only, not {robot.name!r}")
        rec = PlanRecord(steps=self.cfg.iterations)
        with rec.stage("optimise"):
            traj, hist = self.optimize(
                problem.obstacles,
                problem.start,
                problem.goal,
                float(getattr(robot, "radius", 0.0)),
            )
        lo, hi = robot.lower + robot.radius, robot.upper - robot.radius
        traj[1:-1] = np.clip(traj[1:-1], lo, hi)
        rec.detail = {"final_cost": hist[-1], "first_cost": hist[0]}
        return PlanResult(traj, record=rec)
