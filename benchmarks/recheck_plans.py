"""Re-checks the plans a planner wrote (``cdmp bench --plans-dir``) against the problems'
own collision model at states much closer together than any planner's check: each motion
of each plan sampled every ``--step`` rad (C-space units) and every sample checked as a
state. A certified motion check must never pass a plan that this finds colliding.

    cdmp bench --problems F.json --planner rrt-connect --plans-dir P
    python benchmarks/recheck_plans.py F.json P/rrt-connect.plans.json --step 0.001

Prints how many plans were re-checked and which of them collide.
"""

from __future__ import annotations

import argparse

import numpy as np

from cdmp.io import load_plans, load_problems
from cdmp.robots import make_robot


def dense_states(traj: np.ndarray, step: float) -> np.ndarray:
    """``traj (H, D)`` -> its states with each motion split into pieces of at most ``step``
    (max-norm), ends included: ``(M, D)``."""
    out = [traj[:1]]
    for a, b in zip(traj[:-1], traj[1:]):
        n = max(1, int(np.ceil(np.abs(b - a).max() / step)))
        t = np.arange(1, n + 1)[:, None] / n
        out.append((1.0 - t) * a + t * b)
    return np.concatenate(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("problems")
    ap.add_argument("plans")
    ap.add_argument("--step", type=float, default=0.001)
    args = ap.parse_args()
    ps = load_problems(args.problems)
    robot = make_robot(ps.robot, ps.robot_params, ps.bounds)
    planner, plans = load_plans(args.plans, robot.dof)
    checked, bad = 0, []
    for p in ps.problems:
        plan = plans.get(p.id)
        if plan is None or plan.trajectory is None:
            continue
        checker = robot.bind(p.obstacles)
        traj = np.asarray(plan.trajectory, dtype=np.float64)
        if not checker.motions_valid(traj[:-1], traj[1:]).all():
            continue  # not a success under the planner's own check
        checked += 1
        q = dense_states(traj, args.step)
        if not checker.states_valid(q).all():
            bad.append(p.id)
    print(
        f"{planner}: {checked} plans that pass the motion check re-checked every "
        f"{args.step} rad; {len(bad)} collide{': ' + ', '.join(bad) if bad else ''}"
    )


if __name__ == "__main__":
    main()
