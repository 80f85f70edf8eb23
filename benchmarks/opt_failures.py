"""What `cascade-opt`'s failures are: where in the plan the true geometry finds the collision,
and how the drawn candidates look before refinement.

    python benchmarks/opt_failures.py --problems data/panda-val1217.json --num 100

For each problem: the planner's plan is scored against the true geometry (as `cdmp bench`
scores it), and the motions that collide are placed in the plan (the first or last
``--ends`` motions, or between). Beside it, the cascade's own draw for the problem (the
candidates as sampled, before the planner's refinement): how far apart its candidates are
(``--draw`` of them: the mean distance between two candidates' states, over the mean
length of a motion), and how long its first and last motions are against its median motion
(a plan that leaves its start by a jump). Prints the counts and the medians; ``--out``
keeps the rows.
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def draw_stats(c, problem, robot, n: int, seed: int) -> dict:
    """The cascade's ``n`` candidates for ``problem`` as sampled (none screened: the top
    level's first ``n``) -> their spread and end jumps (see the module's docstring)."""
    import torch

    from cdmp.learned.observe import observe

    obs = observe(problem, robot, c.cfg, np.random.default_rng(seed))
    feats = c.encode(torch.as_tensor(obs)[None])
    s = c.norm(torch.as_tensor(problem.start, dtype=torch.float32))[None]
    g = c.norm(torch.as_tensor(problem.goal, dtype=torch.float32))[None]
    x = c.plan_normalised(feats, s, g, n, torch.Generator().manual_seed(seed))
    q = c.denorm(x).numpy().astype(np.float64)  # (n, H, D)
    q[:, 0], q[:, -1] = problem.start, problem.goal
    steps = np.linalg.norm(np.diff(q, axis=1), axis=2)  # (n, H - 1)
    med = np.median(steps, axis=1)
    pair = [np.linalg.norm(q[i] - q[j], axis=1).mean() for i in range(n) for j in range(i)]
    return {
        "spread": float(np.mean(pair) / steps.mean()) if pair else 0.0,
        "first_jump": float(np.median(steps[:, 0] / med)),
        "last_jump": float(np.median(steps[:, -1] / med)),
    }


def main(argv=None) -> None:
    from cdmp.io import atomic_write_text, load_problems
    from cdmp.learned.observe import TruthChecker
    from cdmp.planners import make_planner
    from cdmp.planning import PlannerOptions
    from cdmp.robots import make_robot

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", required=True)
    ap.add_argument("--num", type=int, default=None, help="the first N problems (all)")
    ap.add_argument("--planner", default="cascade-opt")
    ap.add_argument("--ends", type=int, default=2, help="motions at each end counted as 'end'")
    ap.add_argument("--time-limit", type=float, default=1.0)
    ap.add_argument("--draw", type=int, default=4, help="candidates drawn to measure the spread")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    ps = load_problems(a.problems)
    robot = make_robot(ps.robot, ps.robot_params, ps.bounds)
    planner = make_planner(a.planner, PlannerOptions(time_limit=a.time_limit))
    planner.prepare(robot)
    c = planner.cascade_for(robot.name)
    rows = []
    for k, problem in enumerate(ps.problems[: a.num]):
        q = planner.plan(problem, robot, np.random.default_rng(k)).trajectory
        truth = TruthChecker(robot, problem)
        bad_states = ~truth.states_valid(q)
        bad = np.flatnonzero(~truth.motions_valid(q[:-1], q[1:]))
        m = len(q) - 1
        at_end = [int(i) for i in bad if i < a.ends or i >= m - a.ends]
        row = {"k": k, "id": problem.id, "success": not len(bad) and not bad_states.any(),
               "colliding_motions": [int(i) for i in bad], "at_ends": len(at_end),
               "between": len(bad) - len(at_end),
               "states_colliding": int(bad_states.sum())}  # fmt: skip
        row.update(draw_stats(c, problem, robot, a.draw, k))
        rows.append(row)
        print(json.dumps(row), flush=True)
    fails = [r for r in rows if not r["success"]]
    ends_only = sum(r["at_ends"] > 0 and r["between"] == 0 for r in fails)
    print(f"{a.planner}: {len(rows) - len(fails)} of {len(rows)} plans collision-free; of the "
          f"{len(fails)} that collide, {ends_only} collide only in their first or last "
          f"{a.ends} motions, {sum(r['at_ends'] > 0 for r in fails)} there at least")  # fmt: skip
    for key in ("spread", "first_jump", "last_jump"):
        among = np.median([r[key] for r in fails]) if fails else float("nan")
        print(f"  the draw's {key}: median {np.median([r[key] for r in rows]):.2f} (all), "
              f"{among:.2f} (failures)")  # fmt: skip
    if a.out:
        atomic_write_text(a.out, json.dumps(rows))


if __name__ == "__main__":
    main()
