"""Success on the walls layout by how many walls lie between start and goal: each wall of
that layout spans the workspace, so a plan must find one of its gaps for every wall it
crosses, and the route winds the more of them there are.

    python benchmarks/walls_crossed.py --problems data/nav2d-mixed-1253.json \\
        --results mixture=mixture.json,no-walls=no-walls.json

A wall is a line of thin axis-aligned boxes at one coordinate (thinner than ``--thin``
across, longer than that along); it is crossed where start and goal lie on its two sides.
Each results file's planners are all tabulated (``label/planner`` columns), with the expert's
path (``rrt-connect``, where a file has it) as a measure of the route. Prints markdown.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from by_family import counts  # benchmarks/, beside this script


def walls_crossed(problem: dict, thin: float = 0.08) -> int:
    """The number of workspace-spanning walls between a problem's start and goal."""
    lines = set()
    for o in problem["obstacles"]:
        if o["type"] != "box" or abs(o.get("angle", 0.0)) > 1e-9:
            continue
        (cx, cy), (sx, sy) = o["center"], o["size"]
        if sx < thin < sy:
            lines.add((0, round(cx, 4)))  # a wall across y at x = cx
        elif sy < thin < sx:
            lines.add((1, round(cy, 4)))
    s, g = problem["start"], problem["goal"]
    return sum(1 for axis, c in lines if (s[axis] - c) * (g[axis] - c) < 0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--problems", required=True)
    ap.add_argument("--results", required=True, help="label=results.json,...")
    ap.add_argument("--layout", default="walls", help="the problems' layout tag (default walls)")
    ap.add_argument("--thin", type=float, default=0.08, help="a wall's greatest thickness")
    a = ap.parse_args()
    probs = json.load(open(a.problems))["problems"]
    probs = [p for p in probs if a.layout in p.get("tags", [])[1:]]
    if not probs:
        raise SystemExit(f"--problems: no problem of layout {a.layout!r} in {a.problems}")
    crossed = {p["id"]: walls_crossed(p, a.thin) for p in probs}
    group = {i: str(k) for i, k in crossed.items()}  # the other layouts' problems: none
    learned: dict[str, tuple[dict, dict]] = {}  # {column: (problems, successes) per count}
    expert = None
    for item in a.results.split(","):
        label, sep, path = item.partition("=")
        if not sep:
            raise SystemExit(f"--results: {item!r} is not label=results.json")
        for planner, v in json.load(open(path))["planners"].items():
            if planner == "rrt-connect":
                expert = expert or {r["id"]: r for r in v["per_problem"]}
            else:
                learned[f"{label}/{planner}"] = counts(v["per_problem"], group)[:2]
    print("| walls crossed (problems) | " + " | ".join(learned)
          + (" | expert path (rrt-connect) |" if expert else " |"))  # fmt: skip
    print("| --- " * (len(learned) + 1 + bool(expert)) + "|")
    for k in sorted(set(crossed.values())):
        ids = [i for i, c in crossed.items() if c == k]
        cells = [f"{100 * s[str(k)] / n[str(k)]:.1f} %" if n[str(k)] else "-"
                 for n, s in learned.values()]  # fmt: skip
        if expert:
            lengths = [expert[i]["path_length"] for i in ids if expert.get(i, {}).get("success")]
            cells.append(f"{np.mean(lengths):.2f}" if lengths else "-")
        print(f"| {k} ({len(ids)}) | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
