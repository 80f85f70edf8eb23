"""Where a cascade's failures start: for each problem, `cascade` plans as `cdmp bench` does,
and every top-level draw it made on the way (the quick draw, the draws as set, re-planning's
sub-problems) from the problem's start to its goal is densified linearly to the plan's
resolution and checked against the true obstacles. A failure none of whose top-level draws is
free is one the lower level would have had to bend around an obstacle the top level ran
through.

    python benchmarks/top_cover.py --problems data/nav2d-corridors-1257.json --num 60 \\
        --checkpoint disk2d-cascade-mixed

Prints, for successes and failures apart, how many problems had at least one free top-level
draw, and the share of free draws. Re-planning's draws (between states of a plan) are left
out.
"""

from __future__ import annotations

import argparse
import dataclasses
import types

import numpy as np
from planner_ab import _Planned  # benchmarks/, beside this script: prepared once


def main(argv=None) -> None:
    from cdmp.data.hierarchy import densify
    from cdmp.evaluation.bench import run_planner
    from cdmp.io import load_problems
    from cdmp.learned.observe import TruthChecker, violations_many
    from cdmp.planners import make_planner
    from cdmp.planning import PlannerOptions
    from cdmp.robots import make_robot

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", required=True)
    ap.add_argument("--num", type=int, default=None, help="the first N problems (all)")
    ap.add_argument("--checkpoint", default=None, help="default: the bundled one")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    ps = load_problems(a.problems)
    robot = make_robot(ps.robot, ps.robot_params, ps.bounds)
    planner = make_planner("cascade", PlannerOptions(time_limit=1.0, checkpoint=a.checkpoint))
    planner.prepare(robot)
    draws: list = []  # the top level's outputs (normalised) during the current plan
    for c in planner._cascades.values():
        top = c.sample_top

        def kept(self, *args, _top=top, **kw):
            x = _top(*args, **kw)
            draws.append(x.detach().clone())
            return x

        c.sample_top = types.MethodType(kept, c)
    c = next(iter(planner._cascades.values()))

    rows = []
    for k, problem in enumerate(ps.problems[: a.num]):
        draws.clear()
        one = dataclasses.replace(ps, problems=[problem])
        success = run_planner(_Planned(planner), one, a.seed, robot=robot, offset=k)[0][0][
            "success"
        ]
        truth = TruthChecker(robot, problem)
        free = total = 0
        for x in draws:
            lin = c.denorm(densify(x, c.cfg.T // (x.shape[1] - 1))).cpu().numpy()
            lin = lin.astype(np.float64)
            whole = (np.abs(lin[:, 0] - problem.start).max(axis=1) < 1e-4) & (
                np.abs(lin[:, -1] - problem.goal).max(axis=1) < 1e-4
            )  # re-planning's draws span sub-problems: left out
            lin = lin[whole]
            free += int((violations_many(truth, lin).sum(axis=1) == 0).sum())
            total += len(lin)
        rows.append((bool(success), free, total))
    for label, want in (("successes", True), ("failures", False)):
        rr = [r for r in rows if r[0] == want]
        some = sum(r[1] > 0 for r in rr)
        share = sum(r[1] for r in rr) / max(1, sum(r[2] for r in rr))
        pct = 100 * some / max(1, len(rr))
        print(f"{label}: {len(rr)}; with a free top-level draw: {some} ({pct:.0f} %); "
              f"free draws {100 * share:.1f} %")  # fmt: skip


if __name__ == "__main__":
    main()
