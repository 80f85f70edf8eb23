"""Writes MoveIt scene + request YAML pairs of another layout than cdmp's generators (a
shelf of boards on posts, a table, loose cylinders and balls; object poses with primitive
poses under them, orientations as [x, y, z, w], some as mappings), to exercise
``cdmp import moveit`` and the planners on scenes cdmp never generated.

    python benchmarks/moveit_scenes.py --num 200 --seed 0 --out DIR
    cdmp import moveit DIR --out moveit.json
    cdmp bench --problems moveit.json --planner rrt-connect

Start and goal are random joint vectors within the limits; the benchmark leaves those that
are invalid under the model out (``valid: false``), as for any public set.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

LOWER = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
UPPER = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]


def _xyzw(rot: Rotation, as_map: bool):
    x, y, z, w = (float(v) for v in rot.as_quat())
    return {"x": x, "y": y, "z": z, "w": w} if as_map else [x, y, z, w]


def scene(rng: np.random.Generator, i: int) -> dict:
    objs = []
    yaw = Rotation.from_euler("z", rng.uniform(-0.6, 0.6))
    as_map = bool(i % 2)
    # a shelf: two posts and 2-3 boards, all under one object pose
    x0, width, depth = rng.uniform(0.6, 0.85), rng.uniform(0.6, 1.0), rng.uniform(0.25, 0.4)
    boards = sorted(rng.uniform(0.1, 0.9, int(rng.integers(2, 4))))
    prims, poses = [], []
    for z in boards:
        prims.append({"type": "box", "dimensions": [depth, width, 0.02]})
        poses.append({"position": [0.0, 0.0, float(z)], "orientation": [0, 0, 0, 1]})
    for side in (-1, 1):
        prims.append({"type": "box", "dimensions": [depth, 0.02, 1.0]})
        poses.append({"position": [0.0, side * width / 2, 0.5], "orientation": [0, 0, 0, 1]})
    objs.append(
        {
            "id": "shelf",
            "header": {"frame_id": "panda_link0"},
            "pose": {
                "position": [float(x0), float(rng.uniform(-0.2, 0.2)), 0.0],
                "orientation": _xyzw(yaw, as_map),
            },  # fmt: skip
            "primitives": prims,
            "primitive_poses": poses,
        }
    )
    for k in range(int(rng.integers(0, 4))):
        c = [
            float(rng.uniform(0.3, 0.7)),
            float(rng.uniform(-0.7, 0.7)),
            float(rng.uniform(0.1, 0.7)),
        ]
        if np.hypot(c[0], c[1]) < 0.35:
            continue
        if rng.random() < 0.5:
            prim = {
                "type": "cylinder",
                "dimensions": [float(rng.uniform(0.1, 0.3)), float(rng.uniform(0.02, 0.06))],
            }
        else:
            prim = {"type": "sphere", "dimensions": [float(rng.uniform(0.03, 0.08))]}
        tilt = Rotation.from_rotvec(rng.normal(0, 0.5, 3))
        objs.append(
            {
                "id": f"thing_{k}",
                "primitives": [prim],
                "primitive_poses": [
                    {
                        "position": {"x": c[0], "y": c[1], "z": c[2]},
                        "orientation": _xyzw(tilt, True),
                    }
                ],  # fmt: skip
            }
        )
    return {"name": f"shelf_{i:04d}", "world": {"collision_objects": objs}}


def request(rng: np.random.Generator) -> dict:
    names = [f"panda_joint{k}" for k in range(1, 8)]
    start = rng.uniform(LOWER, UPPER).tolist()
    goal = rng.uniform(LOWER, UPPER).tolist()
    return {
        "group_name": "panda_arm",
        "start_state": {
            "joint_state": {"name": names + ["panda_finger_joint1"], "position": start + [0.04]}
        },
        "goal_constraints": [
            {
                "joint_constraints": [
                    {
                        "joint_name": n,
                        "position": v,
                        "tolerance_above": 0.001,
                        "tolerance_below": 0.001,
                        "weight": 1.0,
                    }
                    for n, v in zip(names, goal)
                ]
            }  # fmt: skip
        ],
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--num", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(a.seed)
    for i in range(a.num):
        (out / f"scene{i:04d}.yaml").write_text(yaml.safe_dump(scene(rng, i)))
        (out / f"request{i:04d}.yaml").write_text(yaml.safe_dump(request(rng)))
    print(f"wrote {a.num} scene/request pairs to {out}")


if __name__ == "__main__":
    main()
