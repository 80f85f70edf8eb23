"""Core speed figures (printed, never asserted): batched state validity, the numpy reference
beside it as a ratio, and `cdmp generate` throughput.

    python benchmarks/bench_core.py [--validity-only] [--generate-num N] [--workers W]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np


def bench_validity(n_states: int = 2_000_000, repeats: int = 5) -> None:
    import numba

    from cdmp.geometry import Scene2D, sdf_np
    from cdmp.robots import Disk2D
    from cdmp.scenes.nav2d import make_problem_set

    numba.set_num_threads(1)
    rng = np.random.default_rng(0)
    robot = Disk2D(0.03)
    ps = make_problem_set(20, seed=0)
    q = rng.uniform(-1, 1, (n_states, 2))
    rates, rates_np, rates_m = [], [], []
    nobs = []
    for p in ps.problems:
        checker = robot.bind(p.obstacles)
        nobs.append(len(p.obstacles))
        checker.states_valid(q[:10])
        best = min(_timed(lambda: checker.states_valid(q)) for _ in range(repeats))
        rates.append(n_states / best)
        scene = Scene2D.from_obstacles(p.obstacles)
        m = 200_000
        best_np = min(_timed(lambda: sdf_np(scene, q[:m]) > 0.03) for _ in range(2))
        rates_np.append(m / best_np)
        a, b = q[: m // 4], q[m // 4 : m // 2]
        best_m = min(_timed(lambda: checker.motions_valid(a, b)) for _ in range(2))
        rates_m.append(len(a) / best_m)
    print(f"state validity (numba, 1 thread), nav2d scenes with {min(nobs)}-{max(nobs)} obstacles:")
    print(f"  median {np.median(rates) / 1e6:.2f} M states/s  (min {min(rates) / 1e6:.2f})")
    print(
        f"  numpy reference: {np.median(rates_np) / 1e6:.2f} M states/s  -> ratio "
        f"{np.median(rates) / np.median(rates_np):.1f}x"
    )
    print(f"exact motion validity (capsule test): {np.median(rates_m) / 1e6:.2f} M motions/s")


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def bench_generate(num: int, workers: int | None) -> None:
    from cdmp.data.generate import GenerateConfig, generate

    with tempfile.TemporaryDirectory() as d:
        cfg = GenerateConfig(num=num, seed=12345, shard_size=500)
        t = time.perf_counter()
        generate(cfg, d, workers=workers)
        dt = time.perf_counter() - t
        size = sum(os.path.getsize(os.path.join(d, f)) for f in os.listdir(d))
    w = workers or os.cpu_count()
    print(
        f"cdmp generate nav2d: {num} trajectories in {dt:.1f} s with {w} workers "
        f"-> {num / dt:.0f} trajectories/s; {size / 1e6:.1f} MB on disk"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--validity-only", action="store_true")
    ap.add_argument("--generate-num", type=int, default=4000)
    ap.add_argument("--workers", type=int, default=None)
    a = ap.parse_args()
    print(f"machine: {os.cpu_count()} cpus")
    bench_validity()
    if not a.validity_only:
        bench_generate(a.generate_num, a.workers)


if __name__ == "__main__":
    main()
