"""A problem set from another generator, to show that the harness assumes nothing of nav2d:
a corridor maze in a [0, 10] x [0, 6] workspace, a robot of radius 0.15, walls as long thin
boxes with one gap each, plus round pillars. Written as plain JSON, not through cdmp's types.

    python benchmarks/foreign_problems.py --num 100 --out foreign.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def maze(rng: np.random.Generator, k: int) -> dict:
    obstacles = []
    xs = np.linspace(1.5, 8.5, int(rng.integers(3, 6)))
    for x in xs:
        gap = rng.uniform(0.8, 5.2)
        width = rng.uniform(0.5, 0.9)
        lo, hi = gap - width / 2, gap + width / 2
        if lo > 0:
            obstacles.append({"type": "box", "center": [float(x), lo / 2], "size": [0.08, lo]})
        if hi < 6:
            obstacles.append(
                {"type": "box", "center": [float(x), (hi + 6) / 2], "size": [0.08, 6 - hi]}
            )
    for _ in range(int(rng.integers(0, 6))):
        # pillars keep off the walls, so they never plug a gap (every problem is solvable)
        r = float(rng.uniform(0.1, 0.35))
        x = float(rng.uniform(0.5, 9.5))
        if np.min(np.abs(xs - x)) < r + 0.45:
            continue
        obstacles.append(
            {"type": "circle", "center": [x, float(rng.uniform(0.5, 5.5))], "radius": r}
        )

    def free(p):
        for o in obstacles:
            if o["type"] == "circle":
                if np.hypot(p[0] - o["center"][0], p[1] - o["center"][1]) < o["radius"] + 0.2:
                    return False
            elif (
                abs(p[0] - o["center"][0]) < o["size"][0] / 2 + 0.2
                and abs(p[1] - o["center"][1]) < o["size"][1] / 2 + 0.2
            ):
                return False
        return True

    while True:
        s = [float(rng.uniform(0.3, 1.2)), float(rng.uniform(0.3, 5.7))]
        g = [float(rng.uniform(8.8, 9.7)), float(rng.uniform(0.3, 5.7))]
        if free(s) and free(g):
            break
    return {"id": f"maze-{k:04d}", "obstacles": obstacles, "start": s, "goal": g, "tags": ["maze"]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--num", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    data = {
        "format": "cdmp.problems/v1",
        "robot": "disk2d",
        "robot_params": {"radius": 0.15},
        "bounds": [[0.0, 0.0], [10.0, 6.0]],
        "problems": [maze(rng, k) for k in range(a.num)],
    }
    with open(a.out, "w") as f:
        json.dump(data, f)


if __name__ == "__main__":
    main()
