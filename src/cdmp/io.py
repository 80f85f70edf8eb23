"""Problem, plan and result files (SPEC.md), with validation that names the file and field.

Every reader raises :class:`InputError` for a bad file; the CLI turns it into one line and
exit code 2. Every writer is atomic: a temporary file in the same folder, then a rename, so an
interrupted write never leaves half a file behind.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from cdmp.types import (
    OBSTACLES_2D,
    OBSTACLES_3D,
    Box2D,
    Circle,
    Cuboid,
    Cylinder,
    Obstacle,
    PlanRecord,
    PlanResult,
    Problem,
    ProblemSet,
    Sphere,
    TimedTrajectory,
)

PROBLEMS_FORMAT = "cdmp.problems/v1"
PLANS_FORMAT = "cdmp.plans/v1"
RESULTS_FORMAT = "cdmp.results/v1"

ROBOT_DOF = {"disk2d": 2, "panda": 7, "arm": None}  # an arm's from its URDF


class InputError(Exception):
    """A bad input file: which file, which problem, which field, and what is wrong."""

    def __init__(
        self,
        path: str | os.PathLike | None,
        message: str,
        problem_id: str | None = None,
        field: str | None = None,
    ):
        self.path = None if path is None else str(path)
        self.problem_id = problem_id
        self.field = field
        self.message = message
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = [self.path or "<input>"]
        if self.problem_id is not None:
            parts.append(f"problem {self.problem_id!r}")
        if self.field is not None:
            parts.append(f"field {self.field!r}")
        return ": ".join(parts + [self.message])


# ---------------------------------------------------------------------------------------------
# atomic writing
# ---------------------------------------------------------------------------------------------


def usual_mode(path: str | os.PathLike) -> None:
    """Give a file the mode a plain ``open`` would (0666 less the umask): temporary files
    and safetensors come out 0600."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """``with atomic_path(p) as tmp: write(tmp)``: the writer fills a temporary file beside
    ``p`` (same suffix, so writers that look at it are happy), which is renamed onto ``p``
    only when the block ends without an error; otherwise it is removed. A reader never sees
    half a file, and an interrupted run leaves the old one in place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent
    )
    os.close(fd)
    try:
        yield Path(tmp)
        usual_mode(tmp)  # mkstemp makes 0600
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def _json_default(o: Any):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.floating | np.integer | np.bool_):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, default=_json_default, allow_nan=False) + "\n")


def _read_json(path: str | os.PathLike) -> Any:
    p = Path(path)
    if not p.exists():
        raise InputError(path, "no such file")
    if p.is_dir():
        raise InputError(path, "is a folder, not a file")
    try:
        text = p.read_text()
    except UnicodeDecodeError:
        raise InputError(path, "not a text file (expected JSON)") from None
    try:
        return json.loads(text, parse_constant=lambda c: float(c))
    except json.JSONDecodeError as e:
        raise InputError(
            path, f"not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})"
        ) from None


def _check_format(path, data: Any, expected: str) -> None:
    if not isinstance(data, dict):
        raise InputError(path, f"expected a JSON object with format {expected!r}", field="format")
    fmt = data.get("format")
    if fmt is None:
        raise InputError(path, f"missing (expected {expected!r})", field="format")
    if fmt != expected:
        raise InputError(
            path, f"unknown format tag {fmt!r} (expected {expected!r})", field="format"
        )


# ---------------------------------------------------------------------------------------------
# field checkers
# ---------------------------------------------------------------------------------------------


class _Ctx:
    """Where in the file we are, for error messages."""

    def __init__(self, path, problem_id: str | None = None):
        self.path = path
        self.pid = problem_id

    def err(self, field: str, msg: str) -> InputError:
        return InputError(self.path, msg, problem_id=self.pid, field=field)

    def vector(
        self,
        obj: dict,
        key: str,
        n: int | None,
        prefix: str = "",
        required: bool = True,
        default=None,
    ) -> np.ndarray | None:
        field = f"{prefix}{key}"
        if key not in obj:
            if required:
                raise self.err(field, "missing")
            return default
        v = obj[key]
        if not isinstance(v, list) or not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in v
        ):
            raise self.err(field, f"expected a list of numbers, got {_short(v)}")
        if n is not None and len(v) != n:
            raise self.err(field, f"expected {n} numbers, got {len(v)}")
        a = np.asarray(v, dtype=np.float64)
        if not np.all(np.isfinite(a)):
            raise self.err(field, "contains NaN or infinity")
        return a

    def number(
        self,
        obj: dict,
        key: str,
        prefix: str = "",
        required: bool = True,
        default: float | None = None,
        positive: bool = False,
    ) -> float:
        field = f"{prefix}{key}"
        if key not in obj:
            if required:
                raise self.err(field, "missing")
            return default  # type: ignore[return-value]
        v = obj[key]
        if not isinstance(v, int | float) or isinstance(v, bool):
            raise self.err(field, f"expected a number, got {_short(v)}")
        if not math.isfinite(v):
            raise self.err(field, "is NaN or infinite")
        if positive and v <= 0:
            raise self.err(field, f"must be > 0, got {v}")
        return float(v)

    def matrix(self, obj: dict, key: str, cols: tuple[int, ...], prefix: str = "") -> np.ndarray:
        field = f"{prefix}{key}"
        v = obj[key]
        try:
            a = np.asarray(v, dtype=np.float64)
        except (ValueError, TypeError):
            raise self.err(field, "expected a list of equal-length lists of numbers") from None
        if a.ndim != 2 or a.shape[1] not in cols:
            want = " or ".join(str(c) for c in cols)
            raise self.err(field, f"expected a list of [{want}]-number rows, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise self.err(field, "contains NaN or infinity")
        return a


def _short(v: Any) -> str:
    s = json.dumps(v) if not isinstance(v, float) else repr(v)
    return s if len(s) <= 40 else s[:37] + "..."


def _positive_all(ctx: _Ctx, a: np.ndarray, field: str) -> None:
    if np.any(a <= 0):
        raise ctx.err(field, f"every entry must be > 0, got {a.tolist()}")


def _quaternion(ctx: _Ctx, o: dict, prefix: str) -> tuple[float, ...]:
    q = ctx.vector(o, "quaternion", 4, prefix, required=False, default=np.array([1.0, 0, 0, 0]))
    norm = float(np.linalg.norm(q))
    if norm < 1e-9:
        raise ctx.err(f"{prefix}quaternion", "has zero length")
    return tuple((q / norm).tolist())


def _parse_obstacle(ctx: _Ctx, o: Any, i: int, dim: int) -> Obstacle:
    prefix = f"obstacles[{i}]."
    if not isinstance(o, dict):
        raise ctx.err(f"obstacles[{i}]", f"expected an object, got {_short(o)}")
    t = o.get("type")
    allowed = OBSTACLES_2D if dim == 2 else OBSTACLES_3D
    if t is None:
        raise ctx.err(prefix + "type", "missing")
    if t not in allowed:
        raise ctx.err(
            prefix + "type",
            f"unknown obstacle type {t!r} for a {dim}D robot (known: {', '.join(allowed)})",
        )
    if t == "box":
        c = ctx.vector(o, "center", 2, prefix)
        s = ctx.vector(o, "size", 2, prefix)
        _positive_all(ctx, s, prefix + "size")
        a = ctx.number(o, "angle", prefix, required=False, default=0.0)
        return Box2D(tuple(c.tolist()), tuple(s.tolist()), a)
    if t == "circle":
        c = ctx.vector(o, "center", 2, prefix)
        return Circle(tuple(c.tolist()), ctx.number(o, "radius", prefix, positive=True))
    if t == "cuboid":
        c = ctx.vector(o, "center", 3, prefix)
        s = ctx.vector(o, "size", 3, prefix)
        _positive_all(ctx, s, prefix + "size")
        return Cuboid(tuple(c.tolist()), tuple(s.tolist()), _quaternion(ctx, o, prefix))
    if t == "cylinder":
        c = ctx.vector(o, "center", 3, prefix)
        return Cylinder(
            tuple(c.tolist()),
            ctx.number(o, "radius", prefix, positive=True),
            ctx.number(o, "height", prefix, positive=True),
            _quaternion(ctx, o, prefix),
        )
    c = ctx.vector(o, "center", 3, prefix)
    return Sphere(tuple(c.tolist()), ctx.number(o, "radius", prefix, positive=True))


def obstacle_to_json(o: Obstacle) -> dict[str, Any]:
    if isinstance(o, Box2D):
        return {"type": "box", "center": list(o.center), "size": list(o.size), "angle": o.angle}
    if isinstance(o, Circle):
        return {"type": "circle", "center": list(o.center), "radius": o.radius}
    if isinstance(o, Cuboid):
        return {
            "type": "cuboid",
            "center": list(o.center),
            "size": list(o.size),
            "quaternion": list(o.quaternion),
        }
    if isinstance(o, Cylinder):
        return {
            "type": "cylinder",
            "center": list(o.center),
            "radius": o.radius,
            "height": o.height,
            "quaternion": list(o.quaternion),
        }
    return {"type": "sphere", "center": list(o.center), "radius": o.radius}


# ---------------------------------------------------------------------------------------------
# problems
# ---------------------------------------------------------------------------------------------


# the Panda's robot descriptions (cdmp.robots.panda.kinematics.DESCRIPTIONS) and sphere sets
PANDA_DESCRIPTIONS = ("moveit", "legacy")
PANDA_SPHERES = ("fitted", "urdf")


ARM_FILES = ("urdf", "srdf", "spheres")  # robot_params of an arm that name files


def arm_files(
    params: dict, base: str | os.PathLike | None, source=None, prefix: str = ""
) -> dict[str, str]:
    """An arm's description files from ``params`` (``urdf`` required; ``srdf``, ``spheres``
    optional, ``spheres: "fitted"`` meaning none), relative paths taken from ``base``, each
    checked to exist -> ``{key: absolute path}``; errors name ``source`` and the field
    (``prefix + key``)."""
    out = {}
    for key in ARM_FILES:
        v = params.get(key)
        if v is None or (key == "spheres" and v == "fitted"):
            if key == "urdf":
                raise InputError(source, "an arm needs its URDF", field=f"{prefix}urdf")
            continue
        if not isinstance(v, str) or not v:
            raise InputError(source, f"expected a file name, got {v!r}", field=f"{prefix}{key}")
        p = Path(v).expanduser()
        if not p.is_absolute() and base is not None:
            p = Path(base) / p
        if not p.is_file():
            raise InputError(source, f"no such file: {str(p)!r}", field=f"{prefix}{key}")
        out[key] = str(p.resolve())
    return out


def parse_problems(data: Any, path: str | os.PathLike | None = None) -> ProblemSet:
    """Validate a decoded ``cdmp.problems/v1`` object into a :class:`ProblemSet`."""
    _check_format(path, data, PROBLEMS_FORMAT)
    ctx = _Ctx(path)
    robot = data.get("robot")
    if robot is None:
        raise ctx.err("robot", "missing")
    if robot not in ROBOT_DOF:
        raise ctx.err("robot", f"unknown robot {robot!r} (known: {', '.join(ROBOT_DOF)})")
    dof = ROBOT_DOF[robot]
    params = data.get("robot_params", {})
    if not isinstance(params, dict):
        raise ctx.err("robot_params", f"expected an object, got {_short(params)}")
    if robot == "arm":  # its files, relative to the problem file; its joints' number is the
        # URDF's, checked where the robot is built (invalid_endpoints)
        base = Path(path).parent if path is not None else None
        params = {**params, **arm_files(params, base, path, "robot_params.")}
    if robot == "panda":
        for key, allowed in (("description", PANDA_DESCRIPTIONS), ("spheres", PANDA_SPHERES)):
            if key in params and params[key] not in allowed:
                raise ctx.err(
                    f"robot_params.{key}",
                    f"unknown {key} {params[key]!r} (known: {', '.join(allowed)})",
                )
    if robot == "disk2d" and "radius" in params:
        r = ctx.number(params, "radius", "robot_params.")
        if r < 0:
            raise ctx.err("robot_params.radius", f"must be >= 0, got {r}")
    for key in ("max_speed", "max_acceleration") if robot == "disk2d" else ():
        if key in params and not ctx.number(params, key, "robot_params.") > 0:
            raise ctx.err(f"robot_params.{key}", f"must be > 0, got {params[key]}")
    bounds = None
    if robot == "disk2d":
        if "bounds" in data:
            bounds = ctx.matrix(data, "bounds", (2,))
            if bounds.shape != (2, 2):
                raise ctx.err(
                    "bounds", f"expected [[xmin, ymin], [xmax, ymax]], got shape {bounds.shape}"
                )
            if np.any(bounds[0] >= bounds[1]):
                raise ctx.err("bounds", "each minimum must be below its maximum")
        else:
            bounds = np.array([[-1.0, -1.0], [1.0, 1.0]])
    probs = data.get("problems")
    if probs is None:
        raise ctx.err("problems", "missing")
    if not isinstance(probs, list):
        raise ctx.err("problems", f"expected a list, got {_short(probs)}")
    if not probs:
        raise ctx.err("problems", "is empty")
    seen: set[str] = set()
    problems = []
    dim = 2 if robot == "disk2d" else 3
    if dof is None:  # an arm: as many joints as the first start has, in every problem
        first = probs[0].get("start") if isinstance(probs[0], dict) else None
        dof = len(first) if isinstance(first, list) and first else 1
    for k, p in enumerate(probs):
        if not isinstance(p, dict):
            raise ctx.err(f"problems[{k}]", f"expected an object, got {_short(p)}")
        pid = p.get("id")
        if not isinstance(pid, str) or not pid:
            raise InputError(path, "missing or not a non-empty string", field=f"problems[{k}].id")
        if pid in seen:
            raise InputError(path, "duplicate id", problem_id=pid, field="id")
        seen.add(pid)
        pc = _Ctx(path, pid)
        obs = p.get("obstacles", [])
        if not isinstance(obs, list):
            raise pc.err("obstacles", f"expected a list, got {_short(obs)}")
        obstacles = [_parse_obstacle(pc, o, i, dim) for i, o in enumerate(obs)]
        start = pc.vector(p, "start", dof)
        goal = pc.vector(p, "goal", dof)
        cloud = None
        if p.get("pointcloud") is not None:
            cloud = pc.matrix(p, "pointcloud", (dim,))
        tags = p.get("tags", [])
        if not isinstance(tags, list) or not all(isinstance(t, str) for t in tags):
            raise pc.err("tags", "expected a list of strings")
        problems.append(Problem(pid, obstacles, start, goal, cloud, list(tags)))
    return ProblemSet(robot, dict(params), problems, bounds)


def load_problems(path: str | os.PathLike) -> ProblemSet:
    """Read and validate a ``cdmp.problems/v1`` file; raises :class:`InputError`."""
    return parse_problems(_read_json(path), path)


def problems_to_json(ps: ProblemSet) -> dict[str, Any]:
    out: dict[str, Any] = {
        "format": PROBLEMS_FORMAT,
        "robot": ps.robot,
        "robot_params": ps.robot_params,
    }
    if ps.bounds is not None:
        out["bounds"] = np.asarray(ps.bounds).tolist()
    rows = []
    for p in ps.problems:
        row: dict[str, Any] = {
            "id": p.id,
            "obstacles": [obstacle_to_json(o) for o in p.obstacles],
            "start": np.asarray(p.start).tolist(),
            "goal": np.asarray(p.goal).tolist(),
        }
        if p.pointcloud is not None:
            row["pointcloud"] = np.asarray(p.pointcloud).tolist()
        if p.tags:
            row["tags"] = list(p.tags)
        rows.append(row)
    out["problems"] = rows
    return out


def save_problems(path: str | os.PathLike, ps: ProblemSet) -> None:
    write_json(path, problems_to_json(ps))


def invalid_endpoints(ps: ProblemSet, robot, path=None) -> dict[str, str]:
    """Problems whose start or goal is itself invalid under ``robot``: ``{id: reason}``. A
    start or goal with another number of joints than the robot's is an input error (in
    ``path``).

    SPEC.md: these are not planning failures; the benchmark reports them apart.
    """
    bad: dict[str, str] = {}
    for p in ps.problems:
        for name in ("start", "goal"):  # an arm's joints are known once its URDF is read
            n = len(getattr(p, name))
            if n != robot.dof:
                raise InputError(path, f"has {n} joint values; the {ps.robot} has {robot.dof}",
                                 problem_id=p.id, field=name)  # fmt: skip
    for p in ps.problems:
        checker = robot.bind(p.obstacles)
        for name, q in (("start", p.start), ("goal", p.goal)):
            if not robot.within_limits(q[None])[0]:
                bad[p.id] = f"{name}: outside the robot's limits/bounds"
                break
            if not checker.states_valid(q[None])[0]:
                bad[p.id] = f"{name}: in collision"
                break
    return bad


# ---------------------------------------------------------------------------------------------
# plans
# ---------------------------------------------------------------------------------------------


def plans_to_json(
    planner: str, problems_file: str | None, plans: Iterable[tuple[str, PlanResult]]
) -> dict[str, Any]:
    rows = []
    for pid, r in plans:
        row = {
            "id": pid,
            "trajectory": None if r.trajectory is None else np.asarray(r.trajectory).tolist(),
            "time_s": float(r.time_s),
            "record": _jsonable(r.record.to_dict()),
            "info": _jsonable(r.record.detail),  # SPEC's free-form field: planner extras
        }
        if r.timed is not None:
            row["timed"] = r.timed.to_dict()
        rows.append(row)
    return {
        "format": PLANS_FORMAT,
        "planner": planner,
        "problems_file": problems_file,
        "plans": rows,
    }


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    return json.loads(json.dumps(d, default=_json_default, allow_nan=True).replace("NaN", "null"))


def save_plans(
    path, planner: str, problems_file: str | None, plans: Iterable[tuple[str, PlanResult]]
) -> None:
    write_json(path, plans_to_json(planner, problems_file, plans))


def load_plans(
    path: str | os.PathLike, dof: int | None = None
) -> tuple[str, dict[str, PlanResult]]:
    """Read a ``cdmp.plans/v1`` file -> ``(planner, {id: PlanResult})``."""
    data = _read_json(path)
    _check_format(path, data, PLANS_FORMAT)
    ctx = _Ctx(path)
    plans = data.get("plans")
    if not isinstance(plans, list):
        raise ctx.err("plans", "missing or not a list")
    out: dict[str, PlanResult] = {}
    for k, row in enumerate(plans):
        if not isinstance(row, dict) or not isinstance(row.get("id"), str):
            raise ctx.err(f"plans[{k}].id", "missing or not a string")
        pc = _Ctx(path, row["id"])
        traj = row.get("trajectory")
        if traj is not None:
            traj = pc.matrix(row, "trajectory", (dof,) if dof else (2, 7))
        t = pc.number(row, "time_s", required=False, default=0.0)
        rec = row.get("record")
        if rec is not None and not isinstance(rec, dict):
            raise pc.err("record", "not an object")
        try:  # files written before the record existed have only "info"
            record = PlanRecord.from_dict(rec) if rec else PlanRecord(detail=row.get("info") or {})
        except TypeError as e:
            raise pc.err("record", f"bad plan record ({e})") from None
        timed = _read_timed(pc, row, traj) if row.get("timed") is not None else None
        out[row["id"]] = PlanResult(traj, t, record, timed)
    return str(data.get("planner", "?")), out


def _read_timed(pc: _Ctx, row: dict, traj: np.ndarray | None) -> TimedTrajectory:
    """A plan's ``timed`` object (SPEC: cdmp.plans/v1) -> :class:`TimedTrajectory`."""
    d = row["timed"]
    if not isinstance(d, dict):
        raise pc.err("timed", "not an object")
    dof = None if traj is None else traj.shape[1]
    ts = d.get("t")
    if not isinstance(ts, list) or not ts:
        raise pc.err("timed.t", "missing or empty")
    t = pc.matrix({"t": [[v] for v in ts]}, "t", (1,), "timed.")[:, 0]
    if np.any(np.diff(t) < 0):
        raise pc.err("timed.t", "times must not decrease")
    arrays = []
    for key in ("positions", "velocities", "accelerations"):
        if key not in d:
            raise pc.err(f"timed.{key}", "missing")
        a = pc.matrix(d, key, (dof,) if dof else (2, 7), "timed.")
        if a.shape[0] != len(t):
            raise pc.err(f"timed.{key}", f"{a.shape[0]} rows for {len(t)} times")
        arrays.append(a)
    return TimedTrajectory(
        t, *arrays, d.get("limits") or {}, d.get("collision_free"), str(d.get("library", "")),
        int(d.get("densify_rounds", 0)), float(d.get("stretch", 1.0)),
        str(d.get("follows", "spline")),
    )  # fmt: skip


# ---------------------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------------------


def save_results(path, results: dict[str, Any]) -> None:
    results = dict(results)
    results["format"] = RESULTS_FORMAT
    write_json(path, results)


def load_results(path) -> dict[str, Any]:
    data = _read_json(path)
    _check_format(path, data, RESULTS_FORMAT)
    if not isinstance(data.get("planners"), dict):
        raise InputError(path, "missing or not an object", field="planners")
    return data
