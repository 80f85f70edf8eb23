"""The expert's plans/s with each post-processing step certified against certifying only the
final plan (``ExpertConfig.certify_last``), on the same problems in one process, and every
plan of both re-certified against the true geometry afterwards.

    python benchmarks/expert_speed.py --domain panda-mixed --num 30 --seed 777 --hybrid

Each variant makes the same shard (``make_shard``: the same problems, the same OMPL seed),
``--repeats`` times in turn (each then, last, each, last, ...). Prints per variant: plans/s
(the median over repeats), the mean and median path length, the median and 90th percentile
of the largest third difference (jerk per state index), how many plans the true check passes,
and how many plans the two variants share exactly.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np


def main(argv=None) -> None:
    from cdmp.data.generate import GenerateConfig, make_shard
    from cdmp.robots import path_valid
    from cdmp.scenes import make_domain

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", default="panda-mixed")
    ap.add_argument("--num", type=int, default=30)
    ap.add_argument("--seed", type=int, default=777)
    ap.add_argument("--hybrid", action="store_true", help="the smoothing spline, as --hybrid")
    ap.add_argument("--repeats", type=int, default=2)
    a = ap.parse_args(argv)
    domain = make_domain(a.domain)
    robot = domain.robot()  # its kernels compiled before the clock starts
    base = replace(domain.expert_config(), spline=a.hybrid)
    variants = {"each": replace(base, certify_last=False), "last": replace(base, certify_last=True)}
    times: dict[str, list[float]] = {k: [] for k in variants}
    made: dict[str, dict] = {}
    for _ in range(a.repeats):
        for name, expert in variants.items():
            cfg = GenerateConfig(domain=a.domain, num=a.num, seed=a.seed, shard_size=a.num,
                                 expert=expert)  # fmt: skip
            t0 = time.perf_counter()
            made[name] = make_shard(cfg, 0)
            times[name].append(time.perf_counter() - t0)
    for name, arrays in made.items():
        tr = arrays["trajectory"]
        length = np.linalg.norm(np.diff(tr, axis=1), axis=2).sum(axis=1)
        jerk = np.abs(np.diff(tr, n=3, axis=1)).max(axis=(1, 2))
        valid = sum(
            path_valid(robot.bind(domain.unpack({k: v[i] for k, v in arrays.items()})), tr[i])
            for i in range(len(tr))
        )
        rate = len(tr) / float(np.median(times[name]))
        print(f"{name}: {rate:.2f} plans/s ({', '.join(f'{t:.1f}' for t in times[name])} s), "
              f"path mean {length.mean():.3f} median {np.median(length):.3f}, jerk median "
              f"{np.median(jerk):.5f} p90 {np.quantile(jerk, 0.9):.5f}, true check passes "
              f"{valid}/{len(tr)}")  # fmt: skip
    ratio = np.median(times["each"]) / np.median(times["last"])
    same = sum(np.array_equal(x, y) for x, y in
               zip(made["each"]["trajectory"], made["last"]["trajectory"]))  # fmt: skip
    print(f"last / each: {ratio:.2f}x the plans/s; {same} of {a.num} plans identical")


if __name__ == "__main__":
    main()
