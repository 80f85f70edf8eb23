"""The leave-one-layout-out table: each model's success per 2D layout, and for each model
trained without one layout, its success there beside its success on the layouts it saw.

    python benchmarks/layout_splits.py --problems data/nav2d-mixed-1231.json \\
        --results clutter=bundled.json,mixture=mixed.json,no-walls=mixed-no-walls.json,...

A label ``no-<layout>`` marks a model trained without that layout, the label ``mixture`` the
model trained on them all (each left-out model is compared with it, planner by planner). A
``+<variant>`` after either names a way of training (``no-walls+d4``, ``mixture+d4``): a
left-out model is compared with the mixture's model of its variant where there is one. Each
results file's planners are all tabulated (``label/planner`` columns). Prints markdown.
"""

from __future__ import annotations

import argparse
import json

from by_family import counts  # benchmarks/, beside this script


def layout_of(tags: list[str]) -> str:
    """A nav2d problem's layout: its second tag (clutter, the benchmark's, has none)."""
    return tags[1] if len(tags) > 1 else "clutter"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--problems", required=True)
    ap.add_argument("--results", required=True, help="label=results.json,...")
    a = ap.parse_args()
    lay = {p["id"]: layout_of(p.get("tags", [])) for p in json.load(open(a.problems))["problems"]}
    layouts = sorted(set(lay.values()), key=lambda k: (k != "clutter", k))
    cols: dict[str, dict[str, tuple[int, int]]] = {}  # {column: {layout: (successes, n)}}
    for item in a.results.split(","):
        label, path = item.split("=", 1)
        for planner, v in json.load(open(path))["planners"].items():
            n, k, _ = counts(v["per_problem"], lay)
            cols[f"{label}/{planner}"] = {L: (k[L], n[L]) for L in layouts}

    def pct(k, n):
        return f"{100 * k / n:.1f} %" if n else "-"

    print("| layout (problems) | " + " | ".join(cols) + " |")
    print("| --- " * (len(cols) + 1) + "|")
    for L in layouts:
        n = next(iter(cols.values()))[L][1]
        cells = []
        for name, c in cols.items():
            cell = pct(*c[L])
            held = name.split("/", 1)[0].split("+", 1)[0] == f"no-{L}"
            cells.append(f"**{cell}** (left out)" if held else cell)
        print(f"| {L} ({n}) | " + " | ".join(cells) + " |")
    print()
    print("| model | left-out layout | its success there | on the layouts it saw | "
          "the whole mixture's model there (same planner) | gap, points |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- |")
    for name, c in cols.items():
        if not name.startswith("no-"):
            continue
        label, planner = name.split("/", 1)
        base, _, variant = label.partition("+")
        left = base.removeprefix("no-")
        if left not in layouts:
            raise SystemExit(f"--results: label {label!r} leaves out {left!r}, not a layout "
                             f"of {a.problems} ({', '.join(layouts)})")  # fmt: skip
        seen = [sum(c[L][i] for L in layouts if L != left) for i in (0, 1)]
        # the label "mixture" marks the whole mixture (of the same variant where there is one)
        whole = cols.get(f"mixture+{variant}/{planner}") if variant else None
        whole = whole or cols.get(f"mixture/{planner}")
        ref, gap = "-", "-"
        if whole and whole[left][1] and c[left][1]:
            ref = pct(*whole[left])
            gap = f"{100 * (c[left][0] / c[left][1] - whole[left][0] / whole[left][1]):+.1f}"
        print(f"| {name} | {left} | {pct(*c[left])} | {pct(*seen)} | {ref} | {gap} |")


if __name__ == "__main__":
    main()
