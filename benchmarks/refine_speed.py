"""Refinement's numba kernels against the torch and scipy forms they replace, on real scenes.

    python benchmarks/refine_speed.py --problems data/panda-val1217.json --num 20

For each problem: the distance field of the scene's check points (the 2 cm surface grid the
planner refines against), made by scipy (distance transform, hole filling) and by numba;
then 30 refinement steps of 4 straight start-to-goal candidates, with the arm's cost by
torch's autograd and by the numba kernel. Prints the median times and their ratios (in one
process, the two forms alternating on each problem), and how far apart the results lie.
Printed, never asserted.
"""

from __future__ import annotations

import argparse
import time


def main(argv=None) -> None:
    import numpy as np
    import torch

    from cdmp.cascade.refine import REACH, DistanceField, RefineConfig, refine
    from cdmp.io import load_problems
    from cdmp.learned.observe import check_points
    from cdmp.robots import make_robot

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", required=True)
    ap.add_argument("--num", type=int, default=20)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--candidates", type=int, default=4)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    ps = load_problems(a.problems)
    robot = make_robot(ps.robot, ps.robot_params, ps.bounds)
    if robot.dof != 7:
        raise SystemExit(f"{a.problems}: an arm's problems are needed (robot {ps.robot!r})")
    rng = np.random.default_rng(0)
    times: dict[str, list[float]] = {k: [] for k in ("field scipy", "field numba",
                                                      "refine torch", "refine numba")}  # fmt: skip
    field_diff, traj_diff = [], []
    for k, p in enumerate(ps.problems[: a.num]):
        pts = check_points(None, p, 0.02)
        fields = {}
        for fast in (k % 2 == 0, k % 2 == 1):  # who goes first alternates
            t0 = time.perf_counter()
            fields[fast] = DistanceField.from_points(pts, within=REACH, signed=True, fast=fast)
            times["field numba" if fast else "field scipy"].append(time.perf_counter() - t0)
        field_diff.append(float((fields[True].values - fields[False].values).abs().mean()))
        ends = np.stack([p.start, p.goal])
        bend = rng.normal(0, 0.3, (a.candidates, 1, 7)) * np.sin(np.linspace(0, np.pi, 48))[
            None, :, None]  # fmt: skip
        trajs = ends[0] + np.linspace(0, 1, 48)[None, :, None] * (ends[1] - ends[0]) + bend
        trajs = np.clip(trajs, robot.lower, robot.upper)
        out = {}
        for fast in (k % 2 == 0, k % 2 == 1):
            cfg = RefineConfig(iterations=a.steps, step_out=True, respace=True, fast=fast)
            t0 = time.perf_counter()
            out[fast] = refine(trajs, fields[True], robot, cfg)
            times["refine numba" if fast else "refine torch"].append(time.perf_counter() - t0)
        traj_diff.append(float(np.abs(out[True] - out[False]).max()))
    med = {k: 1000 * float(np.median(v[1:] if len(v) > 1 else v)) for k, v in times.items()}
    print(f"{len(times['field numba'])} problems ({a.problems}), {a.threads} threads; median "
          f"ms (the first, which compiles, left out):")  # fmt: skip
    print(f"  field:  scipy {med['field scipy']:.1f}, numba {med['field numba']:.1f} "
          f"({med['field scipy'] / med['field numba']:.1f}x); mean |difference| "
          f"{np.mean(field_diff) * 1000:.2f} mm")  # fmt: skip
    print(f"  refine ({a.steps} steps x {a.candidates} candidates): torch "
          f"{med['refine torch']:.1f}, numba {med['refine numba']:.1f} "
          f"({med['refine torch'] / med['refine numba']:.1f}x); largest joint difference "
          f"{max(traj_diff):.2e} rad")  # fmt: skip


if __name__ == "__main__":
    main()
