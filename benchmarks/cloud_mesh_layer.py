"""The Panda's cloud check with and without its mesh layer, against the exact check:
the spheres alone, the layer with each grid point's plane alone ("planes"), the layer with
what each point stands for (its face's cell: "mesh").

States and short motions near each problem's start and goal (where contact is close by
design), MoveIt's Panda, the check's grid (spacing 0.02, margin 0.001, the problem's ends
relieved): colliding states (motions) each check calls free, free ones it calls colliding,
and its cost per state, per sampled motion (the search's test) and per certified motion.

    python benchmarks/cloud_mesh_layer.py --problems data/panda-val1217.json --num 20
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from cdmp.io import load_problems
from cdmp.learned.observe import CloudChecker, check_cover, check_points_normals
from cdmp.robots.panda.robot import Panda


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", required=True)
    ap.add_argument("--num", type=int, default=20)
    ap.add_argument("--per-end", type=int, default=100, help="states near each end")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    g = np.random.default_rng(a.seed)
    robot = Panda()
    checks = ("spheres", "planes", "mesh")
    rows = {k: dict(collide_free=0, free_refused=0, free=0, colliding=0, m_collide_free=0,
                    m_free_refused=0, m_free=0, m_colliding=0, t_state=0.0, t_sampled=0.0,
                    t_cert=0.0, n_state=0, n_motion=0) for k in checks}  # fmt: skip
    for p in load_problems(a.problems).problems[: a.num]:
        pts, nrm = check_points_normals(None, p, 0.02)
        cover = check_cover(p, 0.02, pts)
        ends = np.stack([p.start, p.goal])
        truth = robot.bind(p.obstacles)
        q = np.repeat(ends, a.per_end, axis=0) + g.normal(0, 0.04, (2 * a.per_end, 7))
        qb = q + g.normal(0, 0.08, q.shape)
        want = truth.states_valid(q)
        ok = truth.motions_valid(q, qb)
        for name, normals in (("spheres", None), ("planes", nrm.normal), ("mesh", nrm)):
            c = CloudChecker(pts, robot, 0.001, ends, cover, normals)
            c.states_valid(q[:2])
            c.for_search().motions_valid(q[:2], qb[:2])
            c.motions_valid(q[:2], qb[:2])
            c._known.clear()
            r = rows[name]
            t0 = time.perf_counter()
            got = c.states_valid(q)
            t1 = time.perf_counter()
            c.for_search().motions_valid(q, qb)
            t2 = time.perf_counter()
            cert = c.motions_valid(q, qb)
            t3 = time.perf_counter()
            r["t_state"] += t1 - t0
            r["t_sampled"] += t2 - t1
            r["t_cert"] += t3 - t2
            r["n_state"] += len(q)
            r["n_motion"] += len(q)
            r["collide_free"] += int((got & ~want).sum())
            r["free_refused"] += int((~got & want).sum())
            r["free"] += int(want.sum())
            r["colliding"] += int((~want).sum())
            r["m_collide_free"] += int((cert & ~ok).sum())
            r["m_free_refused"] += int((~cert & ok).sum())
            r["m_free"] += int(ok.sum())
            r["m_colliding"] += int((~ok).sum())
    n = 2 * a.per_end
    print(f"{a.num} problems of {a.problems}, {n} states and motions near the ends each")
    for name, r in rows.items():
        print(
            f"{name:8s} states: {r['collide_free']} of {r['colliding']} colliding called free, "
            f"{r['free_refused']} of {r['free']} free refused "
            f"({100 * r['free_refused'] / max(r['free'], 1):.1f} %); motions (certified): "
            f"{r['m_collide_free']} of {r['m_colliding']} colliding certified, "
            f"{r['m_free_refused']} of {r['m_free']} free refused "
            f"({100 * r['m_free_refused'] / max(r['m_free'], 1):.1f} %); "
            f"{1e6 * r['t_state'] / r['n_state']:.1f} us a state, "
            f"{1e6 * r['t_sampled'] / r['n_motion']:.0f} us a sampled motion, "
            f"{1e6 * r['t_cert'] / r['n_motion']:.0f} us a certified motion"
        )


if __name__ == "__main__":
    main()
