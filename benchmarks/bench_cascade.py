"""Cascade speed on this machine (printed, never asserted): single-problem latency (p50, p95)
and batched throughput (plans/s), with rrt-connect on the same problems as the baseline; the
sampling network's forward pass (the inference-only U-Net against the module) and the image
check (the pixel kernel against the nearest-centre tree), each as a ratio.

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
    names = ("cascade", "cascade-fallback", "cascade-norepair", "rrt-connect")
    for name in names:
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
    for name in names[:-1]:
        r = np.median(rows[name]) / np.median(rows["rrt-connect"])
        print(f"{name} / rrt-connect median latency ratio: {r:.1f}x")

    # batched: many problems' top level, lower level and candidates in one sampler call each
    c = Cascade.load(a.checkpoint or bundled_checkpoint("disk2d"))
    gen = torch.Generator().manual_seed(0)
    probs = ps.problems[: a.batch]
    imgs = torch.as_tensor(np.stack([observe_image(p, robot.bounds) for p in probs]))
    s = c.norm(torch.as_tensor(np.stack([p.start for p in probs]), dtype=torch.float32))
    g = c.norm(torch.as_tensor(np.stack([p.goal for p in probs]), dtype=torch.float32))
    for n in (1, c.sampling.candidates):
        t = time.perf_counter()
        with torch.no_grad():
            c.plan_normalised(c.encode(imgs), s, g, n, gen)
        dt = time.perf_counter() - t
        print(
            f"batched sampling, {len(probs)} problems x {n} candidates: "
            f"{len(probs) / dt:.1f} plans/s ({1000 * dt / len(probs):.1f} ms/problem)"
        )
    bench_parts(c, ps, robot)


def _ms(fn, repeats: int = 20) -> float:
    fn()
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    return 1000 * (time.perf_counter() - t) / repeats


def bench_parts(c, ps, robot) -> None:
    """The two kernels sampling spends its time in, each against its reference."""
    from cdmp.learned.observe import ImageChecker, observe_image
    from cdmp.models.fast import FastUnet

    sp = c.sampling
    d = c.cfg.state_dim
    cond_dim = c.models[1].unet.mid1.film[1].in_features
    top = c.cfg.horizon(c.cfg.levels)
    windows = (top - 1) // 2  # the level below the top refines windows of 3 coarse states
    for k, rows, h in ((c.cfg.levels, sp.top_candidates, top),
                       (1, sp.candidates * windows, c.cfg.horizon(1))):  # fmt: skip
        unet = c.models[k].unet
        x = torch.randn(rows, h, d)
        cond = torch.randn(1, cond_dim).expand(rows, cond_dim).contiguous()
        ref = torch.randn(rows, h, unet.ref_dim) if unet.ref_dim else None
        fast = FastUnet(unet)
        with torch.no_grad():
            slow_ms, fast_ms = _ms(lambda: unet(x, cond, ref)), _ms(lambda: fast(x, cond, ref))
        print(f"level {k} forward, {rows} rows x {h}: module {slow_ms:.2f} ms, inference U-Net "
              f"{fast_ms:.2f} ms ({slow_ms / fast_ms:.2f}x)")  # fmt: skip
    q = np.random.default_rng(0).uniform(-0.97, 0.97, (40_000, 2))
    check = ImageChecker.from_image(observe_image(ps.problems[0], robot.bounds), robot.bounds,
                                    robot.radius, sp.check_margin)  # fmt: skip
    kernel = _ms(lambda: check.states_valid(q), 5)
    tree = _ms(lambda: check.distance(q) > robot.radius + sp.check_margin, 5)
    print(
        f"image check, {len(q)} states: pixel kernel {1000 * kernel / len(q):.2f} µs/state, "
        f"nearest-centre tree {1000 * tree / len(q):.2f} µs/state ({tree / kernel:.1f}x)"
    )


if __name__ == "__main__":
    main()
