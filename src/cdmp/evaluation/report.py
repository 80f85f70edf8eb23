"""``cdmp report``: every planner on the same test problems, written up as the paper's tables
(Markdown + CSV), the plan-cost figure and the learning-efficiency curve (PNG), with the
per-problem results in ``cdmp.results/v1``."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import numpy as np

from cdmp.io import atomic_path, atomic_write_text, save_results

TABLE1 = ["mpinets", "diffuser", "edmp", "hdiffuser", "cascade"]
TABLE2 = ["rrt-connect", "chomp", "cascade"]
# Table III's planners; its unguided column takes ``cascade-unguided`` (no guide at all: on
# images the bundled sampling guides the top level away from the observed obstacles) where
# it ran, else ``cascade`` (the same planner where the observation is a point cloud)
TABLE3 = {
    ("cascade", "none"): "cascade-unguided",
    ("cascade", "gt"): "cascade-gt",
    ("cascade", "noisy"): "cascade-noisy",
    ("no repair", "none"): "cascade-norepair-unguided",
    ("no repair", "gt"): "cascade-norepair-gt",
    ("no repair", "noisy"): "cascade-norepair-noisy",
}
ALL = list(dict.fromkeys(TABLE1 + TABLE2 + list(TABLE3.values()) + ["rrt-star"]))
UNGUIDED_ELSE = {"cascade-unguided": "cascade", "cascade-norepair-unguided": "cascade-norepair"}

# The paper's success rates (%), printed beside ours: Tables I-III of
# shared/paper/cascaded-diffusion-motion-planning.tex. The 2D column is its Turtlebot task; the
# Panda's are MπNets' hybrid and global test sets ("hybrid / global"); Table III is global only.
PAPER_SUCCESS = {
    "disk2d": {"mpinets": "71.0", "diffuser": "82.4", "edmp": "88.16", "hdiffuser": "87.4",
               "cascade": "91.2", "rrt-connect": "100.0", "chomp": "46.25"},
    "panda": {"mpinets": "95.33 / 75.06", "diffuser": "90.45 / 68.14",
              "edmp": "94.43 / 80.3", "hdiffuser": "97.4 / 80.71", "cascade": "98.0 / 85.13",
              "rrt-connect": "100.0 / 100.0", "chomp": "31.61 / 26.67"},
}  # fmt: skip
PAPER_TABLE3 = {  # the Panda, global: (no guidance, ground-truth guidance, noisy guidance)
    "cascade": ("85.13", "92.31", "90.95"),
    "no repair": ("82.74", "85.62", "80.61"),
}


def _pct(x):
    return "–" if x is None else f"{100 * x:.1f}"


def _sec(x):
    return "–" if x is None else (f"{x:.3f}" if x >= 0.01 else f"{x:.5f}")


def write_tables(results: dict, out: Path, robot: str | None = None) -> str:
    """Markdown of tables 1-3 from a results dict, the paper's success rates beside ours when
    ``robot`` (default: the results' own ``robot``) is one the paper measured; also one CSV
    per table."""
    P = results["planners"]
    robot = robot or results.get("robot")
    paper = PAPER_SUCCESS.get(robot or "", {})
    paper_head = {"disk2d": "paper success % (2D)", "panda": "paper success % (hybrid / global)"}
    lines = [
        f"# cdmp report: {results['n_problems']} problems "
        f"({results['n_invalid']} invalid, left out)",
        "",
        f"Problems: `{results.get('problems_file')}`; machine: {results.get('machine')}.",
        "Times are wall-clock seconds of each planner's own call (median); success in %.",
        "",
    ]

    def table(title, names, fname):
        rows = [["planner", "success %", "median time s", "p95 time s", "median path length"]]
        if paper:
            rows[0].append(paper_head[robot])
        for n in names:
            if n in P:
                r = P[n]
                ml = r.get("median_path_length")
                rows.append(
                    [
                        n,
                        _pct(r["success_rate"]),
                        _sec(r["median_time_s"]),
                        _sec(r["p95_time_s"]),
                        "–" if ml is None else f"{ml:.3f}",
                    ]
                    + ([paper.get(n, "–")] if paper else [])
                )
            elif n in paper:  # the paper's figure stays in view beside a planner not run
                rows.append([n, "not run", "–", "–", "–", paper[n]])
        _csv(out / fname, rows)
        lines.extend([f"## {title}", "", _md(rows), ""])

    table("Table 1: learned planners", TABLE1, "table1.csv")
    table("Table 2: cascade vs classical planners", TABLE2 + ["rrt-star"], "table2.csv")
    rows = [["", "no guidance", "guidance w/ ground truth", "noisy guidance"]]
    used = []
    for var in ("cascade", "no repair"):
        names = [TABLE3[(var, g)] for g in ("none", "gt", "noisy")]
        if names[0] not in P:
            names[0] = UNGUIDED_ELSE[names[0]]
        used += [n for n in names if n in P]
        rows.append([var] + [_pct(P[n]["success_rate"]) if n in P else "–" for n in names])
    if robot == "panda":
        rows += [[f"{var} (paper, global)", *PAPER_TABLE3[var]] for var in ("cascade", "no repair")]
    _csv(out / "table3.csv", rows)
    lines.extend(
        ["## Table 3: cascade with/without repair x guidance (success %)", "", _md(rows), "",
         "Planners: " + ", ".join(f"`{n}`" for n in used) + ".", ""]
    )  # fmt: skip
    shown = set(TABLE1) | set(TABLE2) | {"rrt-star"} | set(used)
    others = [n for n in P if n not in shown]
    if others:  # e.g. cascade-fallback: beyond the paper's tables
        table("Other planners", others, "others.csv")
    return "\n".join(lines)


def _md(rows) -> str:
    head = "| " + " | ".join(rows[0]) + " |"
    sep = "|" + "|".join(["---"] * len(rows[0])) + "|"
    return "\n".join([head, sep] + ["| " + " | ".join(map(str, r)) + " |" for r in rows[1:]])


def _csv(path: Path, rows) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        csv.writer(f).writerows(rows)


def plan_cost_figure(results: dict, out: Path, names=("diffuser", "hdiffuser", "cascade")):
    """Path length of each planner's successful plans, on the problems all of them solved."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    P = results["planners"]
    names = [n for n in names if n in P]
    if not names:
        return None
    ok = None
    per = {}
    for n in names:
        d = {r["id"]: r["path_length"] for r in P[n]["per_problem"] if r.get("success")}
        per[n] = d
        ok = set(d) if ok is None else ok & set(d)
    ids = sorted(ok or [])
    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    if ids:
        ax.boxplot([[per[n][i] for i in ids] for n in names], showfliers=False)
        ax.set_xticks(range(1, len(names) + 1), names)
    ax.set_ylabel("path length (workspace units)")
    ax.set_title(f"plan cost on the {len(ids)} problems all solved")
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return {n: float(np.mean([per[n][i] for i in ids])) if ids else None for n in names}


def curve_figure(curves: dict[str, list[tuple[int, float]]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    for name, pts in curves.items():
        if pts:
            ax.plot([p[0] for p in pts], [100 * p[1] for p in pts], "o-", label=name)
    ax.set_xlabel("training steps (each curve's name says of what)")
    ax.set_ylabel("success (%)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)


def write_report(
    results: dict, out: str | os.PathLike, curves: dict | None = None, robot: str | None = None
) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    save_results(out / "results.json", results)
    md = write_tables(results, out, robot)
    costs = plan_cost_figure(results, out / "plan-cost.png")
    if costs:
        md += (
            "\n## Plan cost\n\n![plan cost](plan-cost.png)\n\nMean path length on the "
            "problems all solved: "
            + ", ".join(f"{n} {v:.3f}" for n, v in costs.items() if v is not None)
            + "\n"
        )
    if curves:
        curve_figure(curves, out / "learning-curve.png")
        md += "\n## Learning efficiency\n\n![learning curve](learning-curve.png)\n"
        atomic_write_text(out / "learning-curve.json", json.dumps(curves))
    atomic_write_text(out / "README.md", md)
    return out / "README.md"
