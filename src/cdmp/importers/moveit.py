"""MoveIt scene + request YAML pairs (as MotionBenchMaker writes them) -> Panda problems.

A scene file is a ``moveit_msgs/PlanningScene`` (``world.collision_objects``: each with
``primitives`` of type ``box`` / ``cylinder`` / ``sphere`` and ``primitive_poses`` whose
orientation is ``[x, y, z, w]``, optionally under an object ``pose``); a request file is a
``moveit_msgs/MotionPlanRequest`` (``start_state.joint_state`` and joint-space
``goal_constraints``). A pair shares its name once ``scene``/``request`` is taken out
(``scene0001.yaml`` + ``request0001.yaml``). Anything cdmp cannot represent (meshes, planes,
pose goals, another robot's joints) is an :class:`~cdmp.io.InputError` naming file and field.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from cdmp.geometry.shapes3d import matrix_to_quat, quat_to_matrix
from cdmp.io import InputError
from cdmp.types import Cuboid, Cylinder, Obstacle, Problem, ProblemSet, Sphere

JOINTS = [f"panda_joint{i}" for i in range(1, 8)]


def _load(path: Path) -> dict:
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise InputError(path, f"not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise InputError(path, "expected a YAML mapping at the top")
    return data


def _vec(path, v: Any, n: int, field: str, keys: str) -> np.ndarray:
    """``[a, b, ...]`` or ``{x: a, y: b, ...}`` -> ``(n,)``."""
    if isinstance(v, dict):
        try:
            v = [v[k] for k in keys]
        except KeyError as e:
            raise InputError(path, f"missing {e.args[0]!r}", field=field) from None
    try:
        a = np.asarray(v, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(path, f"expected {n} numbers, got {v!r}", field=field) from None
    if a.shape != (n,) or not np.isfinite(a).all():
        raise InputError(path, f"expected {n} finite numbers, got {v!r}", field=field)
    return a


def _pose(path, p: Any, field: str) -> np.ndarray:
    """A pose (position + orientation ``[x, y, z, w]``) -> ``(4, 4)``; missing = identity."""
    t = np.eye(4)
    if p is None:
        return t
    if not isinstance(p, dict):
        raise InputError(path, "expected a pose mapping", field=field)
    if "position" in p:
        t[:3, 3] = _vec(path, p["position"], 3, f"{field}.position", "xyz")
    if "orientation" in p:
        x, y, z, w = _vec(path, p["orientation"], 4, f"{field}.orientation", "xyzw")
        if np.linalg.norm([w, x, y, z]) < 1e-9:
            raise InputError(path, "zero-length quaternion", field=f"{field}.orientation")
        t[:3, :3] = quat_to_matrix([w, x, y, z])
    return t


def read_scene(path: Path) -> list[Obstacle]:
    data = _load(path)
    world = data.get("world") or {}
    objects = world.get("collision_objects") or []
    if not isinstance(objects, list):
        raise InputError(path, "expected a list", field="world.collision_objects")
    out: list[Obstacle] = []
    for i, o in enumerate(objects):
        f = f"world.collision_objects[{i}]"
        if not isinstance(o, dict):
            raise InputError(path, "expected a mapping", field=f)
        for other in ("meshes", "planes"):
            if o.get(other):
                raise InputError(
                    path, f"{other} cannot be represented (primitives only)", field=f"{f}.{other}"
                )
        op = o.get("operation", 0)
        if op not in (0, "0", "ADD", "add", "\x00", b"\x00"):
            raise InputError(
                path, f"only ADD operations are supported, got {op!r}", field=f"{f}.operation"
            )
        base = _pose(path, o.get("pose"), f"{f}.pose")
        prims = o.get("primitives") or []
        # newer MoveIt puts the object's pose in ``pose`` and may leave primitive poses out
        poses = o.get("primitive_poses") or ([None] * len(prims) if o.get("pose") else [])
        if len(prims) != len(poses):
            raise InputError(
                path, f"{len(prims)} primitives but {len(poses)} primitive_poses", field=f
            )
        for j, (pr, ps) in enumerate(zip(prims, poses)):
            pf = f"{f}.primitives[{j}]"
            t = base @ _pose(path, ps, f"{f}.primitive_poses[{j}]")
            kind = pr.get("type") if isinstance(pr, dict) else None
            kind = {1: "box", 2: "sphere", 3: "cylinder", 4: "cone"}.get(kind, kind)
            kind = str(kind).lower()
            dims = pr.get("dimensions")
            centre = tuple(t[:3, 3].tolist())
            quat = matrix_to_quat(t[:3, :3])
            if kind == "box":
                d = _vec(path, dims, 3, f"{pf}.dimensions", "xyz")
                out.append(Cuboid(centre, tuple(d.tolist()), quat))
            elif kind == "cylinder":  # MoveIt: [height, radius]
                h, r = _vec(path, dims, 2, f"{pf}.dimensions", "hr")
                out.append(Cylinder(centre, float(r), float(h), quat))
            elif kind == "sphere":
                (r,) = _vec(path, dims, 1, f"{pf}.dimensions", "r")
                out.append(Sphere(centre, float(r)))
            else:
                raise InputError(path, f"primitive type {pr.get('type')!r} cannot be represented "
                                 "(box, cylinder, sphere)", field=f"{pf}.type")  # fmt: skip
            if min(np.atleast_1d(np.asarray(dims, dtype=float))) <= 0:
                raise InputError(path, "dimensions must be > 0", field=f"{pf}.dimensions")
    return out


def _joints(path, names, values, field: str) -> np.ndarray:
    if not isinstance(names, list) or not isinstance(values, list) or len(names) != len(values):
        raise InputError(path, "names and positions must be lists of one length", field=field)
    by = dict(zip(names, values))
    missing = [j for j in JOINTS if j not in by]
    if missing:
        raise InputError(
            path, f"no value for {missing[0]} (a Panda's 7 arm joints are needed)", field=field
        )
    return _vec(path, [by[j] for j in JOINTS], 7, field, "")


def read_request(path: Path) -> tuple[np.ndarray, np.ndarray]:
    data = _load(path)
    js = (data.get("start_state") or {}).get("joint_state") or {}
    start = _joints(path, js.get("name"), js.get("position"), "start_state.joint_state")
    goals = data.get("goal_constraints") or []
    if not goals:
        raise InputError(path, "no goal constraints", field="goal_constraints")
    g = goals[0]
    jc = g.get("joint_constraints") or []
    if not jc:
        kinds = [k for k in ("position_constraints", "orientation_constraints") if g.get(k)]
        what = " and ".join(kinds) or "no joint constraints"
        raise InputError(path, f"only joint-space goals can be represented ({what} given)",
                         field="goal_constraints[0].joint_constraints")  # fmt: skip
    names = [c.get("joint_name") for c in jc]
    values = [c.get("position") for c in jc]
    goal = _joints(path, names, values, "goal_constraints[0].joint_constraints")
    return start, goal


def _key(path: Path, word: str) -> str:
    return re.sub(word, "", path.stem, flags=re.IGNORECASE)


def import_moveit(directory: str | Path, tag: str | None = None) -> ProblemSet:
    """Every scene/request pair under ``directory`` (sorted by name) -> a problem set."""
    d = Path(directory)
    if not d.is_dir():
        raise InputError(d, "not a directory")
    files = sorted(d.rglob("*.yaml")) + sorted(d.rglob("*.yml"))
    scenes = {_key(p, "scene"): p for p in files if "scene" in p.stem.lower()}
    requests = {_key(p, "request"): p for p in files if "request" in p.stem.lower()}
    keys = sorted(set(scenes) & set(requests))
    if not keys:
        raise InputError(d, "no scene*.yaml / request*.yaml pairs found")
    problems = []
    for k in keys:
        start, goal = read_request(requests[k])
        tags = ["moveit"] + ([tag] if tag else [])
        problems.append(
            Problem(f"{d.name}-{k}".strip("-_"), read_scene(scenes[k]), start, goal, tags=tags)
        )
    # MotionBenchMaker's problems were made valid under MoveIt's Panda description
    return ProblemSet("panda", {"description": "moveit"}, problems, None)
