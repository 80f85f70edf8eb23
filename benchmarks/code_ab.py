"""Two (or more) versions of the code compared problem by problem: each version plans in a
process of its own, importing cdmp from its own source folder, and the versions take turns on
every problem (the order reversed on every other one), one plan at a time, so a sitting that
slows down slows all of them alike (`benchmarks/planner_ab.py` compares settings within one
version instead).

    git worktree add /tmp/before REV
    python benchmarks/code_ab.py --problems data/panda-val200.json --num 100 \\
        --planner cascade,cascade-fallback before=/tmp/before/src now=src

Each version is ``NAME=SRC`` (a folder holding the ``cdmp`` package). Each worker plans two
problems first, unscored, so its kernels are compiled before the clock counts. Prints per
planner and version: success (and within the budget), median, p95 and mean time, median path
of the successes and the mean time of each stage; ``--out`` keeps the rows.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys


def serve(problems: str, planner: str, limit: float, checkpoint: str = "") -> None:
    """The worker: reads a problem index per line on stdin, writes its scored row as one
    JSON line (``ready`` once warmed up). ``checkpoint``: the learned planners' ("": the
    bundled default)."""
    import dataclasses

    from cdmp.evaluation.bench import run_planner
    from cdmp.io import load_problems
    from cdmp.planners import make_planner
    from cdmp.planning import PlannerOptions
    from cdmp.robots import make_robot

    ps = load_problems(problems)
    robot = make_robot(ps.robot, ps.robot_params, ps.bounds)
    planner_ = make_planner(
        planner, PlannerOptions(time_limit=limit, checkpoint=checkpoint or None)
    )
    if hasattr(planner_, "prepare"):
        planner_.prepare(robot)

    class Planned:  # prepared once (run_planner prepares what has ``prepare``)
        plan = planner_.plan

    def row(k: int, seed: int) -> dict:
        one = dataclasses.replace(ps, problems=[ps.problems[k]])
        return run_planner(Planned, one, seed, robot=robot, offset=k)[0][0]

    for k in range(min(2, len(ps.problems))):
        row(k, seed=99)  # warm-up, another stream
    print("ready", flush=True)
    for line in sys.stdin:
        print(json.dumps(row(int(line), seed=0), default=float), flush=True)


def _start(name: str, src: str, problems: str, planner: str, limit: float, checkpoint: str):
    env = dict(os.environ, PYTHONPATH=os.path.abspath(src))
    p = subprocess.Popen(
        [sys.executable, os.path.abspath(__file__), "--serve", problems, planner, str(limit),
         checkpoint],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    if p.stdout.readline().strip() != "ready":
        raise SystemExit(f"version {name!r} ({src}): its worker did not start")
    return p


def main(argv=None) -> None:
    import numpy as np

    from cdmp.evaluation.bench import summarize
    from cdmp.io import load_problems

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", required=True)
    ap.add_argument("--num", type=int, default=None, help="the first N problems (all)")
    ap.add_argument("--planner", required=True, help="one or more, comma-separated")
    ap.add_argument("--time-limit", type=float, default=1.0)
    ap.add_argument("--checkpoint", default="", help="the learned planners' (default: bundled)")
    ap.add_argument("--out", default=None, help="a JSON file of every version's rows")
    ap.add_argument("versions", nargs="+", help="NAME=SRC")
    a = ap.parse_args(argv)
    versions = []
    for spec in a.versions:
        name, sep, src = spec.partition("=")
        if not sep or not os.path.isdir(os.path.join(src, "cdmp")):
            raise SystemExit(f"version {spec!r}: expected NAME=SRC, SRC a folder with cdmp/")
        versions.append((name, src))
    n = len(load_problems(a.problems).problems)
    n = n if a.num is None else min(n, a.num)
    out = {}
    for planner in a.planner.split(","):
        workers = [(name, _start(name, src, a.problems, planner, a.time_limit, a.checkpoint))
                   for name, src in versions]  # fmt: skip
        rows: dict[str, list[dict]] = {name: [] for name, _ in workers}
        for k in range(n):
            for name, w in workers if k % 2 == 0 else workers[::-1]:
                w.stdin.write(f"{k}\n")
                w.stdin.flush()
                rows[name].append(json.loads(w.stdout.readline()))
        for _, w in workers:
            w.stdin.close()
            w.wait()
        for name, rr in rows.items():
            s = summarize(rr, a.time_limit)
            times = np.array([r["time_s"] for r in rr])
            stages = ", ".join(f"{k} {1000 * v:.1f}" for k, v in s["mean_stage_s"].items())
            path = s["median_path_length"]
            path = "-" if path is None else f"{path:.2f}"
            print(f"{planner} {name}: success {s['success_rate']:.3f} "
                  f"({s['success_in_budget_rate']:.3f} within the budget), median "
                  f"{1000 * s['median_time_s']:.1f} ms, p95 {1000 * np.percentile(times, 95):.0f}"
                  f" ms, mean {1000 * times.mean():.1f} ms, path {path};"
                  f" stages (mean ms): {stages}", flush=True)  # fmt: skip
        same = sum(len({rows[v][k]["success"] for v, _ in versions}) == 1 for k in range(n))
        print(f"{planner}: the same verdict on {same} of {n}")
        out[planner] = rows
    if a.out:
        from cdmp.io import atomic_write_text

        atomic_write_text(a.out, json.dumps(out, default=float))


if __name__ == "__main__":
    if len(sys.argv) == 6 and sys.argv[1] == "--serve":
        serve(sys.argv[2], sys.argv[3], float(sys.argv[4]), sys.argv[5])
    else:
        main()
