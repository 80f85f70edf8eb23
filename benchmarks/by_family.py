"""Success by scene family of a ``cdmp.results/v1`` file: each problem's family is its second
tag (``panda``/``nav2d`` first), ``+neutral`` when one end is at the neutral pose.

    python benchmarks/by_family.py --problems P.json --results R.json[,R2.json ...]

Prints one line per planner: ``family k/n (%)`` and the planner's check's false passes
(plans its check passed that the true geometry rejects) per family."""

from __future__ import annotations

import argparse
import json
from collections import defaultdict


def family(tags: list[str]) -> str:
    name = tags[1] if len(tags) > 1 else (tags[0] if tags else "-")
    return name + ("+neutral" if any(t.startswith("neutral") for t in tags) else "")


def counts(per_problem: list[dict], fam: dict[str, str]):
    """Per family of the valid problems: ``(problems, successes, plans its check passed
    that collide)``, each ``{family: int}``."""
    from cdmp.evaluation.bench import passed_check

    n, k, lied = defaultdict(int), defaultdict(int), defaultdict(int)
    for r in per_problem:
        if not r.get("valid", True):
            continue
        f = fam.get(r["id"], "-")
        n[f] += 1
        k[f] += bool(r["success"])
        lied[f] += passed_check(r) and not r["collision_free"]
    return n, k, lied


def main() -> None:

    ap = argparse.ArgumentParser()
    ap.add_argument("--problems", required=True)
    ap.add_argument("--results", required=True)
    a = ap.parse_args()
    fam = {p["id"]: family(p.get("tags", [])) for p in json.load(open(a.problems))["problems"]}
    for path in a.results.split(","):
        for name, v in json.load(open(path))["planners"].items():
            n, k, lied = counts(v["per_problem"], fam)
            cells = [f"{f} {k[f]}/{n[f]} ({100 * k[f] / n[f]:.0f} %)" for f in sorted(n)]
            print(f"{name}: " + "; ".join(cells))
            if any(lied.values()):
                print("   passed its check, collides: "
                      + "; ".join(f"{f} {lied[f]}" for f in sorted(n) if lied[f]))  # fmt: skip


if __name__ == "__main__":
    main()
