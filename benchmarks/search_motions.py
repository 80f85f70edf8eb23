"""The motion test a tree search asks, timed on the motions a real search asked: `record`
plans problems with `cascade-fallback` and keeps every motion its searches (and shortcuts)
asked the observed check about, with the verdicts; `time` plans the same problems again (the
same seed rebuilds the same checks), then replays the recorded motions against each
problem's check, three times, and prints microseconds per motion and how many verdicts
differ from the recorded ones (0: the same answers).

Two versions of the code compare on one recording, in one sitting:

    python benchmarks/search_motions.py record --problems data/panda-val1217.json --num 40 \\
        --out /tmp/motions.pkl
    PYTHONPATH=/path/to/other/checkout/src python benchmarks/search_motions.py time \\
        --problems data/panda-val1217.json --num 40 --out /tmp/motions.pkl
    python benchmarks/search_motions.py time --problems data/panda-val1217.json --num 40 \\
        --out /tmp/motions.pkl
"""

from __future__ import annotations

import argparse
import pickle
import time

import numpy as np


def _plan_all(problems, robot, num: int, planner) -> list[list]:
    """Plans the first ``num`` problems (seed 0 each), recording each check's motions ->
    per problem, its checks' recorders ``{"fn": motion test, "ab": [(a, b, verdict)]}``."""
    from cdmp.learned.observe import CloudChecker

    made = CloudChecker.motion_fn
    store: list[dict] = []

    def motion_fn(self):
        fn = made(self)
        rec = {"fn": fn, "ab": []}
        store.append(rec)

        def recorded(s1, s2) -> bool:
            a = np.array([s1[i] for i in range(7)])
            b = np.array([s2[i] for i in range(7)])
            out = fn(s1, s2)
            rec["ab"].append((a, b, out))
            return out

        return recorded

    CloudChecker.motion_fn = motion_fn
    try:
        per = []
        for problem in problems[:num]:
            k = len(store)
            planner.plan(problem, robot, np.random.default_rng(0))
            per.append(store[k:])
        return per
    finally:
        CloudChecker.motion_fn = made


def main(argv=None) -> None:
    from cdmp.io import atomic_path, load_problems
    from cdmp.planners import make_planner
    from cdmp.planning import PlannerOptions
    from cdmp.robots import make_robot

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["record", "time"])
    ap.add_argument("--problems", required=True, help="a Panda problems file")
    ap.add_argument("--num", type=int, default=40)
    ap.add_argument("--out", required=True, help="the recording (written by record)")
    a = ap.parse_args(argv)
    ps = load_problems(a.problems)
    robot = make_robot(ps.robot, ps.robot_params, ps.bounds)
    planner = make_planner("cascade-fallback", PlannerOptions(time_limit=1.0))
    planner.prepare(robot)
    per = _plan_all(ps.problems, robot, a.num, planner)
    if a.mode == "record":
        keep = [[m for rec in recs for m in rec["ab"]] for recs in per]
        with atomic_path(a.out) as tmp, open(tmp, "wb") as f:
            pickle.dump(keep, f)
        print(f"{sum(map(len, keep))} motions of {a.num} problems recorded to {a.out}")
        return
    with open(a.out, "rb") as f:
        keep = pickle.load(f)
    # each problem's first check answers its recorded motions (a problem's checks are one)
    pairs = [(recs[0]["fn"], ab) for recs, ab in zip(per, keep) if recs and ab]
    valid = sum(bool(v) for _, ab in pairs for *_, v in ab)
    for _ in range(3):
        t0, n, differ = time.perf_counter(), 0, 0
        for fn, ab in pairs:
            for qa, qb, want in ab:
                differ += fn(qa, qb) != want
                n += 1
        dt = time.perf_counter() - t0
        print(f"{n} motions ({valid} free): {dt:.3f} s, {1e6 * dt / n:.1f} us a motion, "
              f"{differ} verdicts differ")  # fmt: skip


if __name__ == "__main__":
    main()
