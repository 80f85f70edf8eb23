"""Cascade speed on this machine (printed, never asserted): single-problem latency (p50, p95)
and batched throughput (plans/s), with rrt-connect on the same problems as the baseline.

    python benchmarks/bench_cascade.py [--checkpoint RUN] [--num 50] [--batch 16]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch


def main() -> None:
    from cdmp.cascade.model import Cascade
    from cdmp.learned.observe import observe_image
    from cdmp.planners import PlannerOptions, make_planner
    from cdmp.planning import bundled_checkpoint
    from cdmp.robots import Disk2D
    from cdmp.scenes.nav2d import make_problem_set

    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--num", type=int, default=50)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--seed", type=int, default=4242)
    a = ap.parse_args()
    print(
        f"machine: {os.cpu_count()} cpus, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads"
    )
    ps = make_problem_set(a.num, seed=a.seed)
    robot = Disk2D(0.03)
    opts = PlannerOptions(checkpoint=a.checkpoint)
    rows = {}
    for name in ("cascade", "cascade-norepair", "rrt-connect"):
        planner = make_planner(name, opts)
        rng = np.random.default_rng(0)
        planner.plan(ps.problems[0], robot, rng)  # warm-up (loading, first call)
        times = []
        for p in ps.problems:
            t = time.perf_counter()
            planner.plan(p, robot, rng)
            times.append(time.perf_counter() - t)
        rows[name] = np.array(times)
        print(
            f"{name:18s} latency p50 {1000 * np.median(times):7.1f} ms   "
            f"p95 {1000 * np.percentile(times, 95):7.1f} ms"
        )
    r = np.median(rows["cascade"]) / np.median(rows["rrt-connect"])
    print(f"cascade / rrt-connect median latency ratio: {r:.1f}x")

    # batched: many problems' top level, lower level and candidates in one sampler call each
    c = Cascade.load(a.checkpoint or bundled_checkpoint("disk2d"))
    gen = torch.Generator().manual_seed(0)
    probs = ps.problems[: a.batch]
    imgs = torch.as_tensor(np.stack([observe_image(p, robot.bounds) for p in probs]))
    s = c.norm(torch.as_tensor(np.stack([p.start for p in probs]), dtype=torch.float32))
    g = c.norm(torch.as_tensor(np.stack([p.goal for p in probs]), dtype=torch.float32))
    for n in (1, c.cfg.candidates):
        t = time.perf_counter()
        with torch.no_grad():
            c.plan_normalised(c.encode(imgs), s, g, n, gen)
        dt = time.perf_counter() - t
        print(
            f"batched sampling, {len(probs)} problems x {n} candidates: "
            f"{len(probs) / dt:.1f} plans/s ({1000 * dt / len(probs):.1f} ms/problem)"
        )


if __name__ == "__main__":
    main()
