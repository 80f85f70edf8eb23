"""The observed check's two motion tests, timed on the motions real plans asked about:
`record` plans problems with `cascade-fallback` and keeps every motion its tree searches
(and shortcuts) asked the sampled test about, and every batch of motions it certified, with
the verdicts; `time` plans the same problems again (the same seed rebuilds the same checks),
then replays the recorded motions against each problem's check, three times, and prints the
time per motion and how many verdicts differ from the recorded ones (0 for the sampled
test: the same answers; a certificate may differ where one version's bound is tighter).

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


def _plan_all(problems, robot, num: int, planner) -> list[dict]:
    """Plans the first ``num`` problems (seed 0 each), recording what each asks -> per
    problem ``{"search": [(test, [(a, b, verdict)])], "certify": [(check, [(qa, qb,
    verdicts)])]}``, one entry per check object."""
    from cdmp.learned.observe import CloudChecker

    made, certified = CloudChecker.motion_fn, CloudChecker._certified
    now: dict = {}

    def motion_fn(self):
        fn = made(self)
        asked: list = []
        now["search"].append((fn, asked))

        def recorded(s1, s2) -> bool:
            a = np.array([s1[i] for i in range(7)])
            b = np.array([s2[i] for i in range(7)])
            out = fn(s1, s2)
            asked.append((a, b, out))
            return out

        return recorded

    def certify(self, qa, qb):
        out = certified(self, qa, qb)
        mine = [c for c in now["certify"] if c[0] is self]
        if not mine:
            now["certify"].append((self, []))
            mine = now["certify"][-1:]
        mine[0][1].append((qa.copy(), qb.copy(), out.copy()))
        return out

    CloudChecker.motion_fn, CloudChecker._certified = motion_fn, certify
    try:
        per = []
        for problem in problems[:num]:
            now = {"search": [], "certify": []}
            planner.plan(problem, robot, np.random.default_rng(0))
            per.append(now)
        return per
    finally:
        CloudChecker.motion_fn, CloudChecker._certified = made, certified


def replay(cert, certify) -> tuple[int, int, int]:
    """Each ``(check, batches)`` of ``cert``: its recorded ``(qa, qb, verdicts)`` certified
    again by ``certify(check, qa, qb)`` -> ``(motions, more, fewer)``: how many motions, and
    how many more and fewer are certified than recorded."""
    m = more = fewer = 0
    for check, batches in cert:
        for qa, qb, want in batches:
            got = certify(check, qa, qb)
            more += int((got & ~want).sum())
            fewer += int((want & ~got).sum())
            m += len(qa)
    return m, more, fewer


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
        keep = [
            {
                "search": [m for _, asked in p["search"] for m in asked],
                "certify": [b for _, batches in p["certify"] for b in batches],
            }
            for p in per
        ]
        with atomic_path(a.out) as tmp, open(tmp, "wb") as f:
            pickle.dump(keep, f)
        n_s = sum(len(k["search"]) for k in keep)
        n_c = sum(len(b[0]) for k in keep for b in k["certify"])
        print(f"{n_s} searched and {n_c} certified motions of {a.num} problems: {a.out}")
        return
    with open(a.out, "rb") as f:
        keep = pickle.load(f)
    # each problem's first check answers its recorded motions (a problem's checks are one)
    search = [(p["search"][0][0], k["search"]) for p, k in zip(per, keep)
              if p["search"] and k["search"]]  # fmt: skip
    cert = [(p["certify"][0][0], k["certify"]) for p, k in zip(per, keep)
            if p["certify"] and k["certify"]]  # fmt: skip
    free = sum(bool(v) for _, ab in search for *_, v in ab)
    for _ in range(3):
        t0, n, differ = time.perf_counter(), 0, 0
        for fn, ab in search:
            for qa, qb, want in ab:
                differ += fn(qa, qb) != want
                n += 1
        dt = time.perf_counter() - t0
        t1 = time.perf_counter()
        m, more, fewer = replay(cert, lambda check, qa, qb: check._certified(qa, qb)[0])
        dc = time.perf_counter() - t1
        print(f"sampled: {n} motions ({free} free), {dt:.3f} s, {1e6 * dt / max(n, 1):.1f} us a "
              f"motion, {differ} verdicts differ | certified: {m} motions, {dc:.3f} s, "
              f"{1e6 * dc / max(m, 1):.0f} us a motion, {more} more and {fewer} fewer "
              "certified than recorded")  # fmt: skip


if __name__ == "__main__":
    main()
