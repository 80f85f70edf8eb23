"""Timed trajectories on real plans: how long timing takes, how often the timed path (a spline
through the plan's states) is free at once or after densifying, how much the uniform slow-down
for the sampled limits costs, and how long the plans take to execute.

    python benchmarks/bench_timing.py --domain nav2d --planner cascade --num 100
    python benchmarks/bench_timing.py --domain panda-mixed --planner rrt-connect --num 20
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from cdmp.evaluation.bench import run_planner
from cdmp.planners import make_planner
from cdmp.planning import PlannerOptions
from cdmp.robots import make_robot
from cdmp.robots.timing import TimingConfig, time_parameterize
from cdmp.scenes import make_domain


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", default="nav2d")
    ap.add_argument("--planner", default="cascade")
    ap.add_argument("--num", type=int, default=100)
    ap.add_argument("--seed", type=int, default=31)
    a = ap.parse_args()
    d = make_domain(a.domain)
    ps = d.problem_set([d.sample(a.seed, i) for i in range(a.num)])
    robot = make_robot(ps.robot, ps.robot_params, ps.bounds)
    planner = make_planner(a.planner, PlannerOptions(time_limit=1.0))
    _, plans = run_planner(planner, ps, a.seed)
    by_id = {p.id: p for p in ps.problems}
    cost, rounds, free, dur, stretch, rest = [], [], [], [], [], []
    for pid, r in plans:
        if r.trajectory is None:
            continue
        checker = robot.bind(by_id[pid].obstacles)
        if not (checker.states_valid(r.trajectory).all()
                and checker.motions_valid(r.trajectory[:-1], r.trajectory[1:]).all()):  # fmt: skip
            continue  # only plans that are themselves free
        t0 = time.perf_counter()
        tt = time_parameterize(r.trajectory, robot.timing_limits, TimingConfig(), checker)
        cost.append(time.perf_counter() - t0)
        rounds.append(tt.densify_rounds)
        free.append(bool(tt.collision_free))
        dur.append(tt.duration)
        stretch.append(tt.stretch)
        rest.append(tt.follows == "waypoints")
    n = len(cost)
    rounds_a = np.array(rounds)
    print(f"{a.domain} / {a.planner}: {n} collision-free plans of {len(plans)} timed "
          f"({len(r.trajectory)} states each, last)")  # fmt: skip
    print(f"  timing + check  median {1e3 * np.median(cost):.0f} ms, p95 "
          f"{1e3 * np.percentile(cost, 95):.0f} ms")  # fmt: skip
    print(f"  free as timed   {np.mean(free):.1%}; at once {np.mean(rounds_a == 0):.1%}, "
          f"after 1 / 2+ densifications {np.mean(rounds_a == 1):.1%} / "
          f"{np.mean(rounds_a >= 2):.1%}; on the waypoints, at rest at each, "
          f"{np.mean(rest):.1%}")  # fmt: skip
    print(f"  execution time  median {np.median(dur):.2f} s, p95 {np.percentile(dur, 95):.2f} s")
    kept = np.array(stretch)[~np.array(rest)]
    print(f"  slow-down for the sampled limits (splines)  median x{np.median(kept):.3f}, "
          f"max x{np.max(kept):.3f}")  # fmt: skip


if __name__ == "__main__":
    main()
