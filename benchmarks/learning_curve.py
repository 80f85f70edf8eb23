"""Success vs training steps: the cascade assembled from each level's EMA snapshots at the
same step, run on held-out problems; writes a CSV and a PNG.

    python benchmarks/learning_curve.py RUN --problems F.json --out docs/learning-curve.png

``--vary top`` instead varies the top level alone (its snapshots, then its final weights)
with every lower level at its final weights. An mpinets run (``mpinets.json``) is rolled out
at each snapshot and at its final weights: its success, goal-reached and collision-free
rates.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path


def main() -> None:
    from cdmp.cascade.model import Cascade, read_configs
    from cdmp.cascade.planner import CascadePlanner, CascadeVariant
    from cdmp.evaluation.bench import bench
    from cdmp.io import load_problems
    from cdmp.models.denoiser import Denoiser
    from cdmp.planners import PlannerOptions
    from cdmp.training.loop import load_state

    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("--problems", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--max", type=int, default=200)
    ap.add_argument(
        "--settings",
        default=None,
        help="a cascade.json whose sampling settings are used (default: the bundled "
        "disk2d cascade's, so the curve ends where the model ships)",
    )
    ap.add_argument("--vary", choices=("all", "top"), default="all")
    a = ap.parse_args()
    run = Path(a.run)
    if (run / "mpinets.json").exists():
        ps = load_problems(a.problems)
        ps.problems = ps.problems[: a.max]
        rows = mpinets_rows(run, ps)
        _write(rows, Path(a.out), "training steps", f"mpinets, {len(ps)} held-out problems", "%")
        return
    cfg, _ = read_configs(run)
    if a.settings is None:
        from cdmp.planning import bundled_checkpoint

        a.settings = Path(bundled_checkpoint("disk2d")) / "cascade.json"
    _, sampling = read_configs(a.settings)
    ps = load_problems(a.problems)
    ps.problems = ps.problems[: a.max]
    top = run / "train" / f"level-{cfg.levels}"
    snaps = sorted((top / "snapshots").glob("step-*"))
    final_step = json.loads((top / "final" / "config.json").read_text())["step"]
    if a.vary == "top" and not (top / "snapshots" / f"step-{final_step:07d}").exists():
        snaps.append(top / "final")
    rows = []
    for snap in snaps:
        step = int(final_step) if snap.name == "final" else int(snap.name.split("-")[1])
        models = {}
        for k in range(1, cfg.levels + 1):
            d = run / "train" / f"level-{k}" / "snapshots" / snap.name
            if a.vary == "top":
                d = snap if k == cfg.levels else run / "train" / f"level-{k}" / "final"
            if not d.exists():
                break
            m = Denoiser(cfg.denoiser_config(k))
            m.load_state_dict(load_state(d))
            models[k] = m
        if len(models) != cfg.levels:
            continue
        planners = {}
        for name, rep in (("cascade", True), ("cascade-norepair", False)):
            p = CascadePlanner(name, CascadeVariant(repair=rep), PlannerOptions())
            p._cascades[None] = Cascade(cfg, models, sampling=sampling)
            p.cascade_for = lambda robot, p=p: p._cascades[None]
            planners[name] = p
        res, _ = bench(ps, planners)
        row = {"step": step, **{n: res["planners"][n]["success_rate"] for n in planners}}
        print(row, flush=True)
        rows.append(row)
    xlabel = "training steps per level" if a.vary == "all" else "top-level training steps"
    _write(rows, Path(a.out), xlabel, f"nav2d, {len(ps)} held-out problems")


def mpinets_rows(run: Path, ps) -> list[dict]:
    """An mpinets run's snapshots (and final weights) rolled out on ``ps``: one row each."""
    from cdmp.baselines.mpinets import MPiNetsConfig, MPiNetsPlanner, MPiNetsPolicy
    from cdmp.evaluation.bench import bench
    from cdmp.planners import PlannerOptions
    from cdmp.training.loop import load_state

    cfg = MPiNetsConfig(**json.loads((run / "mpinets.json").read_text())["config"])
    snaps = sorted((run / "train" / "snapshots").glob("step-*"))
    log = (run / "train" / "log.csv").read_text().split()
    final = int(log[-1].split(",")[0])  # the step of the final weights
    if not snaps or int(snaps[-1].name.split("-")[1]) != final:
        snaps.append(run / "policy")
    rows = []
    for snap in snaps:
        m = MPiNetsPolicy(cfg)
        m.load_state_dict(load_state(snap))
        planner = MPiNetsPlanner(PlannerOptions(math.inf))  # the rollout's steps, not the clock
        planner._model = m.eval()
        s = bench(ps, {"mpinets": planner})[0]["planners"]["mpinets"]
        step = final if snap.name == "policy" else int(snap.name.split("-")[1])
        rows.append({"step": step, "success": s["success_rate"],
                     "goal_reached": s["goal_reached_rate"],
                     "collision_free": s["collision_free_rate"]})  # fmt: skip
        print(rows[-1], flush=True)
    return rows


def _write(rows: list[dict], out: Path, xlabel: str, title: str, ylabel: str = "success (%)"):
    """``rows`` to ``out``'s CSV beside it and their curves to ``out`` (PNG)."""
    from cdmp.io import atomic_path

    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out.with_suffix(".csv")) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    plot(rows, out, xlabel, title, ylabel)
    print(f"wrote {out} and {out.with_suffix('.csv')}")


def plot(rows: list[dict], out: Path, xlabel: str, title: str, ylabel: str = "success (%)"):
    from cdmp.evaluation.figures import pyplot, save_figure

    fig, ax = pyplot().subplots(figsize=(5, 3.2))
    steps = [int(r["step"]) for r in rows]
    for name in [k for k in rows[0] if k != "step"]:
        ax.plot(steps, [100 * float(r[name]) for r in rows], "o-", label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    save_figure(fig, out)


if __name__ == "__main__":
    main()
