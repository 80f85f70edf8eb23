"""Planners (or one planner under several sampling settings) compared problem by problem in
one process: on each problem every variant plans in turn, the order reversed on every other
problem, so a sitting that slows down slows all of them alike (separate `cdmp bench` runs
differ by 10-20 % in time between sittings here).

    python benchmarks/planner_ab.py --problems data/panda-val1217.json --num 100 \\
        'before=cascade-fallback:{"top_candidates": 64, "sample_steps": 5}' \\
        'now=cascade-fallback'

Each variant is ``NAME=PLANNER[:JSON]``: the JSON object holds sampling overrides (the
checkpoint's own settings otherwise) and may hold ``time_limit`` (s, default 1) and
``checkpoint`` (this variant's; default ``--checkpoint``, else the bundled one). Prints per
variant: success, median and mean time, median path of the successes, how many plans used
the fallback, and the mean time of each stage (0 where a plan did not run it); ``--out``
keeps the rows.
"""

from __future__ import annotations

import argparse
import json


def parse_variant(spec: str) -> tuple[str, str, float, dict, str | None]:
    """``NAME=PLANNER[:JSON]`` -> ``(name, planner, time limit, sampling overrides,
    checkpoint or None)``."""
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
    return name, planner, limit, sampling, sampling.pop("checkpoint", None)


class _Planned:
    """A planner already prepared: its ``plan`` alone (``run_planner`` prepares a planner
    each time it is given one, a learned one's warm-up plan included)."""

    def __init__(self, planner):
        self.plan = planner.plan


def main(argv=None) -> None:
    import dataclasses

    from cdmp.evaluation.bench import run_planner, summarize
    from cdmp.io import atomic_write_text, load_problems
    from cdmp.planners import make_planner
    from cdmp.planning import PlannerOptions
    from cdmp.robots import make_robot

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", required=True)
    ap.add_argument("--num", type=int, default=None, help="the first N problems (all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--checkpoint", default=None, help="the learned planners' (default: bundled)")
    ap.add_argument("--out", default=None, help="a JSON file of every variant's rows")
    ap.add_argument("variants", nargs="+", help="NAME=PLANNER[:JSON]")
    a = ap.parse_args(argv)
    ps = load_problems(a.problems)
    robot = make_robot(ps.robot, ps.robot_params, ps.bounds)
    variants, limits = [], {}
    for spec in a.variants:
        name, planner, limit, sampling, checkpoint = parse_variant(spec)
        options = PlannerOptions(time_limit=limit, sampling=sampling,
                                 checkpoint=checkpoint or a.checkpoint)  # fmt: skip
        p = make_planner(planner, options)
        if hasattr(p, "prepare"):
            p.prepare(robot)
        variants.append((name, _Planned(p)))
        limits[name] = limit
    rows: dict[str, list[dict]] = {name: [] for name, _ in variants}
    for k, problem in enumerate(ps.problems[: a.num]):
        one = dataclasses.replace(ps, problems=[problem])
        for name, planner in variants if k % 2 == 0 else variants[::-1]:
            # as `cdmp bench` plans and scores it (problem k's own stream: offset k)
            rows[name] += run_planner(planner, one, a.seed, robot=robot, offset=k)[0]
    for name, rr in rows.items():
        s = summarize(rr, limits[name])
        fallback = sum((r.get("record") or {}).get("fallback") is not None for r in rr)
        means = ", ".join(f"{k} {1000 * v:.1f}" for k, v in s["mean_stage_s"].items())
        path = s["median_path_length"]
        inb = s.get("success_in_budget_rate")
        inb = "" if inb is None else f" ({inb:.3f} within the budget)"
        print(f"{name}: success {s['success_rate']:.3f}{inb}, median "
              f"{1000 * s['median_time_s']:.0f}"
              f" ms, mean {1000 * s['mean_time_s']:.0f} ms, path "
              f"{float('nan') if path is None else path:.2f}, fallback on {fallback}; "
              f"mean ms per stage: {means}")  # fmt: skip
    if a.out:
        atomic_write_text(a.out, json.dumps(rows))


if __name__ == "__main__":
    main()
