"""Planners (or one planner under several sampling settings) compared problem by problem in
one process: on each problem every variant plans in turn, the order reversed on every other
problem, so a sitting that slows down slows all of them alike (separate `cdmp bench` runs
differ by 10-20 % in time between sittings here).

    python benchmarks/planner_ab.py --problems data/panda-val1217.json --num 100 \\
        'before=cascade-fallback:{"top_candidates": 64, "sample_steps": 5}' \\
        'now=cascade-fallback'

Each variant is ``NAME=PLANNER[:JSON]``: the JSON object holds sampling overrides (the
checkpoint's own settings otherwise) and may hold ``time_limit`` (s, default 1). Prints per
variant: success, median and mean time, median path of the successes, how many plans used
the fallback, and the mean time of each stage (0 where a plan did not run it); ``--out``
keeps the rows.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def parse_variant(spec: str) -> tuple[str, str, float, dict]:
    """``NAME=PLANNER[:JSON]`` -> ``(name, planner, time limit, sampling overrides)``."""
    name, sep, rest = spec.partition("=")
    if not sep or not name or not rest:
        raise SystemExit(f"variant {spec!r}: expected NAME=PLANNER[:JSON]")
    planner, _, extra = rest.partition(":")
    try:
        sampling = json.loads(extra) if extra else {}
    except json.JSONDecodeError as e:
        raise SystemExit(f"variant {name!r}: its settings are not JSON ({e})") from None
    if not isinstance(sampling, dict):
        raise SystemExit(f"variant {name!r}: its settings must be a JSON object")
    limit = float(sampling.pop("time_limit", 1.0))
    return name, planner, limit, sampling


def main(argv=None) -> None:
    from cdmp.evaluation.metrics import score_trajectory
    from cdmp.io import load_problems
    from cdmp.planners import make_planner
    from cdmp.planning import PlannerOptions
    from cdmp.robots import make_robot

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", required=True)
    ap.add_argument("--num", type=int, default=None, help="the first N problems (all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="a JSON file of every variant's rows")
    ap.add_argument("variants", nargs="+", help="NAME=PLANNER[:JSON]")
    a = ap.parse_args(argv)
    ps = load_problems(a.problems)
    robot = make_robot(ps.robot, ps.robot_params, ps.bounds)
    variants = []
    for spec in a.variants:
        name, planner, limit, sampling = parse_variant(spec)
        p = make_planner(planner, PlannerOptions(time_limit=limit, sampling=sampling))
        if hasattr(p, "prepare"):
            p.prepare(robot)
        variants.append((name, p))
    rows: dict[str, list[dict]] = {name: [] for name, _ in variants}
    for k, problem in enumerate(ps.problems[: a.num]):
        for name, planner in variants if k % 2 == 0 else variants[::-1]:
            # the stream of `cdmp bench`: problem k's own, whatever came before
            rng = np.random.default_rng(np.random.SeedSequence([a.seed, k]))
            t0 = time.perf_counter()
            result = planner.plan(problem, robot, rng)
            elapsed = time.perf_counter() - t0
            score = score_trajectory(robot, problem, result.trajectory)
            rec = result.record.to_dict()
            rows[name].append({"id": problem.id, "success": bool(score.success),
                               "time_s": elapsed, "path_length": score.path_length,
                               "fallback": rec.get("fallback"),
                               "stages": rec.get("stages") or {}})  # fmt: skip
    for name, rr in rows.items():
        stages: dict[str, float] = {}
        for r in rr:
            for s, v in r["stages"].items():
                stages[s] = stages.get(s, 0.0) + v
        paths = [r["path_length"] for r in rr if r["success"]]
        means = ", ".join(f"{s} {1000 * v / len(rr):.1f}" for s, v in stages.items())
        print(f"{name}: success {np.mean([r['success'] for r in rr]):.3f}, "
              f"median {1000 * np.median([r['time_s'] for r in rr]):.0f} ms, "
              f"mean {1000 * np.mean([r['time_s'] for r in rr]):.0f} ms, "
              f"path {np.median(paths) if paths else float('nan'):.2f}, "
              f"fallback on {sum(r['fallback'] is not None for r in rr)}; "
              f"mean ms per stage: {means}")  # fmt: skip
    if a.out:
        from cdmp.io import atomic_write_text

        atomic_write_text(a.out, json.dumps(rows))


if __name__ == "__main__":
    main()
