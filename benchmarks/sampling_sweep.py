"""Success and time of one learned planner over a grid of its sampling settings (DDIM steps x
candidates drawn per problem), on held-out problems: what a model can do when it is given
more samples or more denoising steps, beside what its bundled settings give. Writes a CSV
and a PNG (success against median time, one line per candidate count).

    python benchmarks/sampling_sweep.py diffuser --problems data/nav2d-val.json \\
        --steps 5,20,100 --candidates 4,16,64 --out docs/sampling-diffuser.png

Each setting is one ``cdmp bench`` run with ``--sample-steps S --candidates C`` (and no time
budget, so that a setting is never cut short by the clock; ``--time-limit`` sets one).
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path


def main() -> None:
    from cdmp.evaluation.bench import bench
    from cdmp.io import atomic_path, load_problems
    from cdmp.planners import PlannerOptions, make_planner

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("planner", help="a learned planner of `cdmp bench` (diffuser, cascade, ...)")
    ap.add_argument("--problems", required=True)
    ap.add_argument("--out", required=True, help="PNG; the CSV goes beside it")
    ap.add_argument("--steps", default="5,20,100", help="DDIM steps per level, comma-separated")
    ap.add_argument("--candidates", default="4,16,64", help="plans drawn per problem")
    ap.add_argument("--checkpoint", default=None, help="a run folder (default: bundled)")
    ap.add_argument("--max", type=int, default=None, help="only the first N problems")
    ap.add_argument("--time-limit", type=float, default=math.inf)
    a = ap.parse_args()
    ps = load_problems(a.problems)
    if a.max:
        ps.problems = ps.problems[: a.max]
    rows = []
    for c in (int(x) for x in a.candidates.split(",")):
        for s in (int(x) for x in a.steps.split(",")):
            o = PlannerOptions(
                a.time_limit, checkpoint=a.checkpoint, sampling={"sample_steps": s, "candidates": c}
            )
            r = bench(ps, {a.planner: make_planner(a.planner, o)})[0]["planners"][a.planner]
            row = {"candidates": c, "sample_steps": s, "success": r["success_rate"],
                   "collision_free": r["collision_free_rate"],
                   "median_time_s": r["median_time_s"]}  # fmt: skip
            print(row, flush=True)
            rows.append(row)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out.with_suffix(".csv")) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    plot(rows, out, f"{a.planner}, {len(ps)} held-out problems")
    print(f"wrote {out} and {out.with_suffix('.csv')}")


def plot(rows: list[dict], out: Path, title: str) -> None:
    """Success (%) against median time (s, log), a line per candidate count, each point
    labelled with its DDIM steps."""
    from cdmp.evaluation.figures import pyplot, save_figure

    fig, ax = pyplot().subplots(figsize=(5.2, 3.4))
    for c in sorted({r["candidates"] for r in rows}):
        rs = [r for r in rows if r["candidates"] == c]
        x = [r["median_time_s"] for r in rs]
        y = [100 * r["success"] for r in rs]
        ax.plot(x, y, "o-", label=f"{c} candidates")
        for r, xi, yi in zip(rs, x, y):
            ax.annotate(str(r["sample_steps"]), (xi, yi), fontsize=7,
                        textcoords="offset points", xytext=(3, -9))  # fmt: skip
    ax.set_xscale("log")
    ax.set_xlabel("median time per problem (s); labels: DDIM steps")
    ax.set_ylabel("success (%)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    save_figure(fig, out)


if __name__ == "__main__":
    main()
