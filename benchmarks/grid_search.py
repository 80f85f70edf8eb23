"""The 2D fallback's grid search on chosen problems, look by look: the search as it is
(steered by the coarse distance to go, far cells settled by the block bound) against the
reference (the straight line's estimate, every cell's pixels visited), and each of the two
alone: cells expanded, time, and whether a path was found.

    python benchmarks/grid_search.py --problems data/nav2d-mixed-1260.json --ids 270,752

Each problem's image check is the one `cascade-fallback` makes (256 pixels, the
checkpoint's margin), then its finer looks (512, 1024: ``--looks``).
"""

from __future__ import annotations

import argparse
import time


def main(argv=None) -> None:
    import numpy as np

    from cdmp.io import load_problems
    from cdmp.learned import grid2d
    from cdmp.learned.observe import drawn_image_check
    from cdmp.robots import make_robot

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", required=True)
    ap.add_argument("--ids", required=True, help="problem indices, comma-separated")
    ap.add_argument("--looks", type=int, default=3)
    ap.add_argument("--margin", type=float, default=0.0051, help="the 256-pixel check's")
    a = ap.parse_args(argv)
    ps = load_problems(a.problems)
    robot = make_robot(ps.robot, ps.robot_params, ps.bounds)
    step = 0.25 * float(np.mean((robot.upper - robot.lower) / 64))  # as the planner samples
    expanded: list[int] = []
    plain = grid2d.astar_nb

    def counted(*args):
        out = plain(*args)
        expanded.append(int(out[1]))
        return out

    grid2d.astar_nb = counted
    variants = {"now": (True, True), "coarse only": (True, False), "far only": (False, True),
                "reference": (False, False)}  # fmt: skip
    warm = drawn_image_check(ps.problems[0], robot, 64, 0.02, 0.01)
    for coarse, far in variants.values():  # compiled before the clock counts
        grid2d.grid_plan(warm, ps.problems[0].start, ps.problems[0].goal, 0.01, 1000, coarse, far)
    print("problem  look  variant       found  expanded  time (s)")
    for k in (int(i) for i in a.ids.split(",")):
        p = ps.problems[k]
        check = drawn_image_check(p, robot, 256, a.margin, step)
        for look in grid2d.looks(check, a.looks):
            for name, (coarse, far) in variants.items():
                expanded.clear()
                t = time.perf_counter()
                path = grid2d.grid_plan(look, p.start, p.goal, 0.5 * look.pixel, 1 << 40,
                                        coarse, far)  # fmt: skip
                dt = time.perf_counter() - t
                n = expanded[0] if expanded else 0
                print(f"{k:7d}  {look.grid.shape[0]:4d}  {name:12s}  {path is not None!s:5s}  "
                      f"{n:8d}  {dt:8.3f}")  # fmt: skip


if __name__ == "__main__":
    main()
