"""The Panda's collision models against the exact mesh check, both ways.

    python benchmarks/panda_agreement.py --configs 100000 --out docs/results/panda-agreement.json
    python benchmarks/panda_agreement.py --robot-urdf ARM.urdf [--robot-srdf F] [--robot-spheres F]

Half the configurations are uniform in the joint limits, half near contact (the meshes
within 2 cm of an obstacle, either side); 20 random primitives per scene. For each model:
scene and self collisions the truth sees that the model calls free (must be 0) and free
configurations it calls colliding, with the time per configuration (one thread, batched).
Printed, never asserted.
"""

from __future__ import annotations

import argparse
import json


def main() -> None:
    from tqdm import tqdm

    from cdmp.io import write_json
    from cdmp.robots.panda.agreement import compare, rates
    from cdmp.robots.panda.robot import Panda

    ap = argparse.ArgumentParser()
    ap.add_argument("--configs", type=int, default=4000, help="in all (half near contact)")
    ap.add_argument("--per-scene", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    ap.add_argument("--robot-urdf", default=None, help="another arm (its models, not the Panda's)")
    ap.add_argument("--robot-srdf", default=None)
    ap.add_argument("--robot-spheres", default=None, help="a spherized URDF of that arm")
    a = ap.parse_args()
    which = "moveit"
    if a.robot_urdf:
        from cdmp.robots.arm import Arm, ArmFiles

        which = ArmFiles.from_params({"urdf": a.robot_urdf, "srdf": a.robot_srdf,
                                      "spheres": a.robot_spheres}, ".")  # fmt: skip
        arm = Arm(which)
        alone = Arm(which)
        alone.exact = False
        models = {f"{len(arm.model.s_link)} spheres ({arm.model.sphere_source})": alone,
                  "spheres + exact confirm (cdmp's arm)": arm}  # fmt: skip
    models = models if a.robot_urdf else {
        "vamp spheres (59, spherized URDF)": Panda(description="moveit", spheres="urdf",
                                                    exact=False),
        "fitted spheres (51, cover the meshes)": Panda(description="moveit", exact=False),
        "fitted spheres + exact confirm (cdmp's panda)": Panda(description="moveit"),
    }  # fmt: skip
    half = a.configs // 2
    report = {}
    for label, near, seed in (("uniform", 0.0, a.seed), ("near contact", 0.02, a.seed + 1)):
        with tqdm(total=half, desc=label) as bar:
            res = compare(half, max(1, half // a.per_scene), seed, near, which, models,
                          progress=bar.update)  # fmt: skip
        report[label] = {m: {**c, **{f"{k}_rate": v for k, v in rates(c).items()}}
                         for m, c in res.items()}  # fmt: skip
        print(f"\n{label}: {half} configurations")
        for m, c in res.items():
            r = rates(c)
            print(
                f"  {m}: scene {c['env_missed']}/{c['env_hits']} missed, "
                f"{100 * r['env_extra']:.1f} % of free called colliding; self "
                f"{c['self_missed']}/{c['self_hits']} missed, {100 * r['self_extra']:.1f} %; "
                f"{c['us_per_config']:.1f} us/config"
            )
    if a.out:
        write_json(a.out, {"configs": a.configs, "seed": a.seed, "results": report})
        print(f"wrote {a.out}")
    else:
        print(json.dumps(report)[:0])


if __name__ == "__main__":
    main()
