"""The true check's certified motion test (the spheres' conservative advancement, the
meshes' exact distances near contact: ``ConfirmedChecker.motions_valid``), timed on the
motions real plans asked it about: `record` plans problems with `rrt-connect` (whose
shortcut and smoothing certify against the true geometry), scores each plan, and keeps every
batch of motions certified, with the verdicts; `time` replays them against each problem's
check, three times, and prints the time per motion and how many verdicts differ from the
recorded ones (a tighter bound may certify more; never a colliding one: the tests check
that against dense sampling).

Two versions of the code compare on one recording, in one sitting:

    python benchmarks/true_certificate.py record --problems data/panda-val1217.json --num 40 \\
        --out /tmp/true.pkl
    PYTHONPATH=/path/to/other/checkout/src python benchmarks/true_certificate.py time \\
        --problems data/panda-val1217.json --out /tmp/true.pkl
    python benchmarks/true_certificate.py time --problems data/panda-val1217.json \\
        --out /tmp/true.pkl
"""

from __future__ import annotations

import argparse
import pickle
import time

import numpy as np


def _record(problems, robot, num: int, planner) -> list[list]:
    """Plans and scores the first ``num`` problems (seed 0 each) -> per problem the batches
    ``(qa, qb, verdicts)`` its certified true checks were asked."""
    from cdmp.robots import path_valid
    from cdmp.robots.panda.robot import ConfirmedChecker

    made = ConfirmedChecker.motions_valid
    now: list = []

    def motions_valid(self, qa, qb):
        out = made(self, qa, qb)
        if self.spheres.certified:
            q0 = np.ascontiguousarray(qa, dtype=np.float64).reshape(-1, self.model.dof)
            q1 = np.ascontiguousarray(qb, dtype=np.float64).reshape(-1, self.model.dof)
            now.append((q0.copy(), q1.copy(), out.copy()))
        return out

    ConfirmedChecker.motions_valid = motions_valid
    try:
        per = []
        for problem in problems[:num]:
            now = []
            res = planner.plan(problem, robot, np.random.default_rng(0))
            if res.trajectory is not None:
                path_valid(robot.bind(problem.obstacles), res.trajectory)
            per.append(now)
        return per
    finally:
        ConfirmedChecker.motions_valid = made


def main(argv=None) -> None:
    from search_motions import replay  # benchmarks/, beside this script

    from cdmp.io import atomic_path, load_problems
    from cdmp.planners import make_planner
    from cdmp.planning import PlannerOptions
    from cdmp.robots import make_robot

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["record", "time"])
    ap.add_argument("--problems", required=True, help="a Panda problems file")
    ap.add_argument("--num", type=int, default=40, help="problems planned (record)")
    ap.add_argument("--out", required=True, help="the recording (written by record)")
    a = ap.parse_args(argv)
    ps = load_problems(a.problems)
    robot = make_robot(ps.robot, ps.robot_params, ps.bounds)
    if a.mode == "record":
        planner = make_planner("rrt-connect", PlannerOptions(time_limit=1.0))
        if hasattr(planner, "prepare"):
            planner.prepare(robot)
        per = _record(ps.problems, robot, a.num, planner)
        with atomic_path(a.out) as tmp, open(tmp, "wb") as f:
            pickle.dump(per, f)
        n = sum(len(b[0]) for p in per for b in p)
        ok = sum(int(b[2].sum()) for p in per for b in p)
        print(f"{n} certified motions ({ok} free) of {a.num} problems: {a.out}")
        return
    with open(a.out, "rb") as f:
        per = pickle.load(f)
    checks = [robot.bind(p.obstacles) for p in ps.problems[: len(per)]]
    for c, batches in zip(checks, per):  # compiled and warm before timing
        if batches:
            c.motions_valid(batches[0][0][:1], batches[0][1][:1])
    for _ in range(3):
        t0 = time.perf_counter()
        m, more, fewer = replay(zip(checks, per), lambda check, qa, qb: check.motions_valid(qa, qb))
        dt = time.perf_counter() - t0
        print(f"certified: {m} motions, {dt:.3f} s, {1e6 * dt / max(m, 1):.0f} us a motion, "
              f"{more} more and {fewer} fewer certified than recorded")  # fmt: skip


if __name__ == "__main__":
    main()
