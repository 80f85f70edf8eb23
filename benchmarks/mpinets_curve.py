"""Success of an mpinets run against its training steps: each EMA snapshot (and the final
weights) rolled out on held-out problems; success, goal reached and collision-free rates to
a CSV (and a PNG with ``--plot``).

    python benchmarks/mpinets_curve.py runs/mpinets --problems data/nav2d-val3.json \
        --out docs/mpinets-curve.csv --plot
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path


def main() -> None:
    from cdmp.baselines.mpinets import MPiNetsConfig, MPiNetsPlanner, MPiNetsPolicy
    from cdmp.evaluation.bench import bench
    from cdmp.io import load_problems
    from cdmp.planners import PlannerOptions
    from cdmp.training.loop import load_state

    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("--problems", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--max", type=int, default=200)
    ap.add_argument("--plot", action="store_true")
    a = ap.parse_args()
    run = Path(a.run)
    cfg = MPiNetsConfig(**json.loads((run / "mpinets.json").read_text())["config"])
    ps = load_problems(a.problems)
    ps.problems = ps.problems[: a.max]
    snaps = sorted((run / "train" / "snapshots").glob("step-*"))
    log = (run / "train" / "log.csv").read_text().split()
    final = int(log[-1].split(",")[0])  # the step of the final weights
    if not snaps or int(snaps[-1].name.split("-")[1]) != final:
        snaps.append(run / "policy")
    rows = []
    for snap in snaps:
        step = final if snap.name == "policy" else int(snap.name.split("-")[1])
        m = MPiNetsPolicy(cfg)
        m.load_state_dict(load_state(snap))
        planner = MPiNetsPlanner(PlannerOptions())
        planner._model = m.eval()
        res, _ = bench(ps, {"mpinets": planner})
        s = res["planners"]["mpinets"]
        row = {"step": step, "success": s["success_rate"], "goal_reached": s["goal_reached_rate"],
               "collision_free": s["collision_free_rate"]}  # fmt: skip
        print(row, flush=True)
        rows.append(row)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    if a.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.2))
        for k in ("success", "goal_reached", "collision_free"):
            ax.plot([r["step"] for r in rows], [100 * r[k] for r in rows], "o-", label=k)
        ax.set_xlabel("training steps")
        ax.set_ylabel("%")
        ax.set_title(f"mpinets, {len(ps)} held-out problems")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out.with_suffix(".png"), dpi=130)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
