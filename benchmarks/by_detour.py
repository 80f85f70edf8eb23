"""Success by how much the route winds: each problem's detour is the length of a reference
planner's path (``rrt-connect`` by default, smoothed as `cdmp bench` leaves it) over the
straight distance between start and goal, and every planner of every results file is
tabulated by bins of it.

    python benchmarks/by_detour.py --problems data/nav2d-corridors-1257.json \\
        --results mixture=corridors1257-mixture.json,six=corridors1257-six-layout.json

The reference is taken from the first results file that has it (``--reference`` names
another planner). Problems the reference did not solve, or invalid ones, are left out.
Prints markdown: one row per ``label/planner``, one column per bin (``k/n`` and %).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

EDGES = (1.0, 1.2, 1.5, 2.0, 3.0, np.inf)


def detours(per_problem: list[dict], problems: dict[str, dict]) -> dict[str, float]:
    """``{problem id: path length / straight distance}`` for the solved rows."""
    out = {}
    for r in per_problem:
        p = problems.get(r["id"])
        if p is None or not r.get("success") or r.get("path_length") is None:
            continue
        d = float(np.linalg.norm(np.subtract(p["goal"], p["start"])))
        if d > 0:
            out[r["id"]] = float(r["path_length"]) / d
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", required=True)
    ap.add_argument("--results", required=True, help="label=results.json,...")
    ap.add_argument("--reference", default="rrt-connect", help="the planner whose path measures")
    a = ap.parse_args(argv)
    problems = {p["id"]: p for p in json.load(open(a.problems))["problems"]}
    files = [spec.partition("=")[::2] for spec in a.results.split(",")]
    loaded = [(label, json.load(open(path))["planners"]) for label, path in files]
    ref = next((pl[a.reference] for _, pl in loaded if a.reference in pl), None)
    if ref is None:
        raise SystemExit(f"no results file has {a.reference!r}: give one that does")
    det = detours(ref["per_problem"], problems)
    bins = {i: [] for i in range(len(EDGES) - 1)}
    for pid, v in det.items():
        bins[int(np.searchsorted(EDGES, v, side="right")) - 1].append(pid)
    names = [f"{lo:g}-{hi:g}" if np.isfinite(hi) else f">= {lo:g}" for lo, hi in
             zip(EDGES, EDGES[1:])]  # fmt: skip
    print("| planner | " + " | ".join(f"{n} ({len(bins[i])})" for i, n in enumerate(names))
          + " |")  # fmt: skip
    print("| --- |" + " --- |" * len(names))
    for label, planners in loaded:
        for name, v in planners.items():
            if name == a.reference:
                continue
            ok = {r["id"]: bool(r["success"]) for r in v["per_problem"]}
            cells = []
            for i in bins:
                have = [pid for pid in bins[i] if pid in ok]
                k = sum(ok[pid] for pid in have)
                cells.append(f"{k}/{len(have)} ({100 * k / max(1, len(have)):.0f} %)")
            print(f"| {label}/{name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
