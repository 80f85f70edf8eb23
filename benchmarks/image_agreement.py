"""The 2D learned planners' observation check (an occupancy image, ``ImageChecker`` at the
margin the planners use) against the true geometry, both ways.

    python benchmarks/image_agreement.py --scenes 1000 --out docs/results/image-agreement.json

Per scene (a fresh nav2d problem's obstacles, or another family's with ``--problems F.json``):
states uniform in the workspace and states near contact (the disk's rim within 2 pixels of
an obstacle, either side), and short motions (up to 4 pixels) from the near-contact states.
Counted: what the truth calls colliding and the check calls free (must be 0), and what the
truth calls free and the check colliding. Printed, never asserted.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    from tqdm import tqdm

    from cdmp.io import load_problems, write_json
    from cdmp.learned.observe import CHECK_GROW_PX, drawn_image_check
    from cdmp.robots import make_robot
    from cdmp.scenes import make_domain

    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=200)
    ap.add_argument("--problems", default=None, help="a 2D problem file (default: fresh nav2d)")
    ap.add_argument("--per-scene", type=int, default=400, help="states of each kind")
    ap.add_argument("--margin", type=float, default=0.01, help="the check's (cascade: 0.01)")
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--step", type=float, default=0.0,
                    help="the check's motion sampling (default: a quarter pixel)")  # fmt: skip
    ap.add_argument("--grow", type=float, default=None,
                    help="the obstacles drawn this many pixels larger, given back in the check "
                         f"(default: as the planners' drawn check, {CHECK_GROW_PX})")  # fmt: skip
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    if a.problems:
        ps = load_problems(a.problems)
        problems = ps.problems[: a.scenes]
    else:
        d = make_domain("nav2d")
        ps = d.problem_set([])
        problems = [d.sample(a.seed + 1000, i) for i in range(a.scenes)]
    robot = make_robot(ps.robot, ps.robot_params, ps.bounds)
    px = float(np.mean((robot.upper - robot.lower) / a.image_size))
    g = np.random.default_rng(a.seed)
    counts = {k: np.zeros(4, dtype=np.int64) for k in ("uniform", "near", "motions")}
    grow_px = CHECK_GROW_PX if a.grow is None else a.grow
    t_check = 0.0
    n_checked = 0
    for p in tqdm(problems, desc="scenes"):
        truth = robot.bind(p.obstacles)
        check = drawn_image_check(p, robot, a.image_size, a.margin, a.step, grow_px)
        lo, hi = robot.lower + robot.radius, robot.upper - robot.radius
        uni = g.uniform(lo, hi, size=(a.per_scene, 2))
        # near contact: rejection-sample states whose rim is within 2 px of an obstacle
        cand = g.uniform(lo, hi, size=(40 * a.per_scene, 2))
        near = cand[np.abs(truth.clearance(cand)) <= 2 * px][: a.per_scene]
        step = g.normal(size=near.shape)
        step *= (g.uniform(0, 4 * px, len(near)) / np.linalg.norm(step, axis=1))[:, None]
        ends = np.clip(near + step, lo, hi)
        t0 = time.perf_counter()
        got = {
            "uniform": check.states_valid(uni),
            "near": check.states_valid(near),
            "motions": check.motions_valid(near, ends),
        }
        t_check += time.perf_counter() - t0
        n_checked += len(uni) + len(near)
        want = {
            "uniform": truth.states_valid(uni),
            "near": truth.states_valid(near),
            "motions": truth.motions_valid(near, ends),
        }
        for k in counts:
            # [truth colliding, of them called free, truth free, of them called colliding]
            w, c = want[k], got[k]
            counts[k] += [(~w).sum(), (~w & c).sum(), w.sum(), (w & ~c).sum()]
    report = {"scenes": len(problems), "margin": a.margin, "image_size": a.image_size,
              "pixel": px, "radius": robot.radius, "grow_px": grow_px}  # fmt: skip
    print(f"{len(problems)} scenes, image {a.image_size}², pixel {px:.4f}, radius "
          f"{robot.radius}, margin {a.margin}, obstacles grown {grow_px} px")  # fmt: skip
    for k, (nc, missed, nf, extra) in counts.items():
        report[k] = {"colliding": int(nc), "called_free": int(missed), "free": int(nf),
                     "called_colliding": int(extra)}  # fmt: skip
        print(f"  {k:8s} colliding {nc:7d}, called free {missed:5d} ({missed / max(nc, 1):.3%});"
              f" free {nf:7d}, called colliding {extra:6d} ({extra / max(nf, 1):.1%})")  # fmt: skip
    report["us_per_state"] = 1e6 * t_check / max(n_checked, 1)
    print(f"  check time {report['us_per_state']:.1f} µs per state or motion (batched)")
    if a.out:
        write_json(a.out, report)


if __name__ == "__main__":
    main()
