"""MπNets-style scenes for the Panda: tabletop, cubby, merged cubby, dresser, and their mix.

Each generator draws a scene (cuboids and cylinders, world frame: the robot's base at the
origin, x forward, z up; a floor just below the base) and the gripper poses where start and
goal may lie; start and goal configurations come from collision-free inverse kinematics of
such poses (or the neutral configuration). The parameter ranges follow MπNets' public ones
(see the issue and the README); a problem is a pure function of ``(seed, index)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from cdmp.geometry.shapes3d import matrix_to_quat
from cdmp.types import Cuboid, Cylinder, Obstacle, Problem

FAMILIES = ("tabletop", "cubby", "merged-cubby", "dresser")
FLOOR_TOP = -0.07  # below the base link's spheres


@dataclass(frozen=True)
class PandaSceneConfig:
    """``family``: one of :data:`FAMILIES` or ``mixed`` (MπNets' mixture: 1/12 cubby, 1/12
    merged cubby, 1/6 dresser, 1/6 tabletop, the rest the same families with one end at the
    neutral configuration)."""

    family: str = "mixed"
    ik_seeds: int = 32
    poses_per_end: int = 4  # gripper poses tried per end before the scene is redrawn
    max_tries: int = 40
    min_joint_distance: float = 0.5  # rad, L2 between start and goal
    neutral_noise: float = 0.1  # rad, around the neutral configuration

    def __post_init__(self):
        if self.family not in (*FAMILIES, "mixed"):
            raise ValueError(f"unknown Panda scene family {self.family!r}; known: {FAMILIES}")


def _yaw_quat(yaw: float) -> tuple[float, ...]:
    return matrix_to_quat(Rotation.from_euler("z", yaw).as_matrix())


def _box(frame: np.ndarray, centre, size) -> Cuboid:
    """A cuboid given in a local frame ``(4, 4)`` (world <- local)."""
    c = frame[:3, :3] @ np.asarray(centre, float) + frame[:3, 3]
    return Cuboid(tuple(c.tolist()), tuple(float(s) for s in size), matrix_to_quat(frame[:3, :3]))


def _frame(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    f = np.eye(4)
    f[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    f[:3, 3] = [x, y, z]
    return f


def floor() -> Cuboid:
    return Cuboid((0.5, 0.0, FLOOR_TOP - 0.01), (3.0, 3.0, 0.02))


def _pose(pos, approach: np.ndarray, roll: float) -> np.ndarray:
    """A grasp frame at ``pos`` whose z axis (the approach) is ``approach``, rolled about it."""
    z = approach / np.linalg.norm(approach)
    a = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.stack([x, y, z], axis=1) @ Rotation.from_euler("z", roll).as_matrix()
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = r, pos
    return t


def _pose_fingers(pos, approach: np.ndarray, fingers: np.ndarray) -> np.ndarray:
    """A grasp frame at ``pos``: z axis ``approach``, y axis (the fingers' line) as close to
    ``fingers`` as is orthogonal to it."""
    z = approach / np.linalg.norm(approach)
    y = fingers - np.dot(fingers, z) * z
    y /= np.linalg.norm(y)
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = np.stack([np.cross(y, z), y, z], axis=1), pos
    return t


# ---------------------------------------------------------------------------------------------
# families: each -> (obstacles, [pose sampler per region]); a sampler: rng -> (4, 4)
# ---------------------------------------------------------------------------------------------


def tabletop(rng: np.random.Generator):
    h = 0.0 if rng.random() < 0.35 else float(rng.uniform(0.0, 0.4))
    x0, x1, y0, y1 = 0.3, 1.2, -0.8, 0.8
    obs: list[Obstacle] = [floor(), Cuboid(((x0 + x1) / 2, 0.0, (h + FLOOR_TOP) / 2),
                                           (x1 - x0, y1 - y0, h - FLOOR_TOP))]  # fmt: skip
    placed: list[tuple[float, float, float]] = []
    for _ in range(int(rng.integers(3, 16))):
        for _try in range(20):
            cx, cy = rng.uniform(x0 + 0.1, x1 - 0.1), rng.uniform(y0 + 0.1, y1 - 0.1)
            height = float(rng.uniform(0.05, 0.35))
            if rng.random() < 0.3:
                r = float(rng.uniform(0.05, 0.15))
                o, foot = Cylinder((cx, cy, h + height / 2), r, height), r
            else:
                sx, sy = rng.uniform(0.05, 0.15, 2)
                o = Cuboid(
                    (cx, cy, h + height / 2), (sx, sy, height), _yaw_quat(rng.uniform(0, np.pi))
                )
                foot = float(np.hypot(sx, sy) / 2)
            if all(np.hypot(cx - px, cy - py) > foot + pr for px, py, pr in placed):
                placed.append((cx, cy, foot))
                obs.append(o)
                break

    def over_table(rng):
        pos = [rng.uniform(0.35, 0.8), rng.uniform(-0.6, 0.6), h + rng.uniform(0.1, 0.45)]
        tilt = Rotation.from_rotvec(rng.normal(0, 0.2, 3)).as_matrix()
        return _pose(pos, tilt @ np.array([0.0, 0.0, -1.0]), rng.uniform(-np.pi, np.pi))

    return obs, [over_table, over_table]


def cubby(rng: np.random.Generator, merged: bool = False):
    """A 2 x 2 shelf; start and goal in two pockets (``merged``: adjacent pockets without the
    wall or shelf between them)."""
    left, right = rng.uniform(0.6, 0.8), -rng.uniform(0.6, 0.8)
    bottom, top = rng.uniform(0.1, 0.3), rng.uniform(0.6, 0.8)
    mid = float(np.clip(rng.uniform(0.35, 0.55), bottom + 0.15, top - 0.15))
    front, depth = rng.uniform(0.45, 0.65), rng.uniform(0.2, 0.55)
    th = rng.uniform(0.01, 0.03)
    f = _frame(0.0, 0.0, 0.0, rng.uniform(-np.pi / 18, np.pi / 18))
    back, width, cy = front + depth, left - right, (left + right) / 2
    xm = front + depth / 2
    obs: list[Obstacle] = [
        floor(),
        _box(f, (back + th / 2, cy, (bottom + top) / 2), (th, width, top - bottom)),
        _box(f, (xm, left, (bottom + top) / 2), (depth, th, top - bottom)),
        _box(f, (xm, right, (bottom + top) / 2), (depth, th, top - bottom)),
        _box(f, (xm, cy, top), (depth, width, th)),
        _box(f, (xm, cy, (bottom + FLOOR_TOP) / 2), (depth, width, bottom - FLOOR_TOP)),
    ]
    # pockets (row: 0 low / 1 high, col: 0 right / 1 left); inner walls per pocket pair
    pockets = [(r, c) for r in (0, 1) for c in (0, 1)]
    if merged:
        a = pockets[int(rng.integers(4))]
        b = (1 - a[0], a[1]) if rng.random() < 0.5 else (a[0], 1 - a[1])
    else:
        a, b = (pockets[i] for i in rng.choice(4, 2, replace=False))
    walls = {  # the inner pieces: divider halves (per row) and shelf halves (per column)
        ("v", 0): _box(f, (xm, cy, (bottom + mid) / 2), (depth, th, mid - bottom)),
        ("v", 1): _box(f, (xm, cy, (mid + top) / 2), (depth, th, top - mid)),
        ("h", 0): _box(f, (xm, (right + cy) / 2, mid), (depth, cy - right, th)),
        ("h", 1): _box(f, (xm, (cy + left) / 2, mid), (depth, left - cy, th)),
    }
    if merged:
        gone = ("v", a[0]) if a[0] == b[0] else ("h", a[1])
        walls.pop(gone)
    obs += list(walls.values())
    z_lo, z_hi = (bottom, mid), (mid, top)
    y_lo, y_hi = (right, cy), (cy, left)

    def in_pocket(p):
        def sample(rng):
            z0, z1 = (z_lo, z_hi)[p[0]]
            y0, y1 = (y_lo, y_hi)[p[1]]
            x = rng.uniform(front + 0.08, max(front + 0.09, back - 0.05))
            loc = [x, rng.uniform(y0 + 0.12, y1 - 0.12), rng.uniform(z0 + 0.06, z1 - 0.06)]
            pos = f[:3, :3] @ loc + f[:3, 3]
            approach = f[:3, :3] @ Rotation.from_rotvec(rng.normal(0, 0.1, 3)).apply([1.0, 0, 0])
            roll = np.pi / 2 + rng.choice([0.0, np.pi]) + rng.normal(0, 0.1)  # fingers level
            return _pose(pos, approach, roll)

        return sample

    return obs, [in_pocket(a), in_pocket(b)]


def dresser(rng: np.random.Generator):
    """A chest of drawers facing the robot; start and goal in two opened drawers."""
    width, depth, height = rng.uniform(0.8, 1.2), rng.uniform(0.2, 0.4), rng.uniform(0.55, 0.85)
    yaw = rng.uniform(-np.pi / 3, np.pi / 3)
    f = _frame(rng.uniform(0.55, 0.75), rng.uniform(-0.1, 0.1), 0.0, yaw)
    th = 0.02
    cols, rows = 2, int(rng.integers(2, 4))
    fx = -depth / 2  # the front face (local -x faces the robot)
    obs: list[Obstacle] = [
        floor(),
        _box(f, (0, 0, height - th / 2), (depth, width, th)),  # top
        _box(f, (0, width / 2 - th / 2, height / 2), (depth, th, height)),
        _box(f, (0, -width / 2 + th / 2, height / 2), (depth, th, height)),
        _box(f, (depth / 2 - th / 2, 0, height / 2), (th, width, height)),  # back
    ]
    base = 0.05
    obs.append(_box(f, (0, 0, (base + FLOOR_TOP) / 2), (depth, width, base - FLOOR_TOP)))
    slot_w, slot_h = (width - th) / cols, (height - th - base) / rows
    slots = [(r, c) for r in range(rows) for c in range(cols)]
    # one opened drawer per column: a drawer pulled out above another would roof it over
    opened = [(int(rng.integers(rows)), c) for c in range(cols)]
    if rng.random() < 0.5:
        opened.reverse()
    samplers = []
    for r, c in slots:
        y0 = -width / 2 + th / 2 + c * slot_w
        z0 = base + r * slot_h
        yc, zc = y0 + slot_w / 2, z0 + slot_h / 2
        if (r, c) not in opened:
            obs.append(_box(f, (0, yc, zc), (depth - th, slot_w - th, slot_h - th)))
            continue
        # pulled out far enough to reach into, not so far that it meets the robot's base
        reach = np.linalg.norm(f[:2, :2] @ [fx, 0.0] + f[:2, 3]) - 0.35
        pull = min(rng.uniform(0.8, 0.95) * (depth - th), max(reach, 0.1))
        dw, dh, dd = slot_w - th, slot_h - th, depth - th
        cx = -pull  # the drawer's centre moves out toward the robot
        d_bottom = z0 + th / 2
        wall = max(0.06, 0.5 * dh)  # the drawer's walls: half the slot's height
        zw = d_bottom + wall / 2
        obs += [
            _box(f, (cx, yc, d_bottom + th / 2), (dd, dw, th)),
            _box(f, (cx - dd / 2 + th / 2, yc, zw), (th, dw, wall)),
            _box(f, (cx + dd / 2 - th / 2, yc, zw), (th, dw, wall)),
            _box(f, (cx, yc - dw / 2 + th / 2, zw), (dd, th, wall)),
            _box(f, (cx, yc + dw / 2 - th / 2, zw), (dd, th, wall)),
        ]
        # the part of the drawer outside the carcass, where a gripper can reach in from above
        x_in = (cx - dd / 2 + 2 * th, min(fx - 0.02, cx + dd / 2 - 2 * th))

        def sample(rng, x_in=x_in, yc=yc, dw=dw, zb=d_bottom):
            loc = [rng.uniform(*x_in) if x_in[1] > x_in[0] else x_in[0],
                   yc + rng.uniform(-0.25, 0.25) * dw, zb + rng.uniform(0.03, 0.1)]  # fmt: skip
            pos = f[:3, :3] @ loc + f[:3, 3]
            # down into the drawer, leaning away from the carcass (the arm on the robot's side)
            a = rng.uniform(0.0, 0.5)
            approach = f[:3, :3] @ [np.sin(a), 0.0, -np.cos(a)]
            # fingers along the drawer's width, the hand's thin side along its pull
            return _pose_fingers(pos, approach, f[:3, 1] * rng.choice([-1.0, 1.0]))

        samplers.append(sample)
    return obs, samplers


BUILDERS = {
    "tabletop": tabletop,
    "cubby": cubby,
    "merged-cubby": lambda rng: cubby(rng, merged=True),
    "dresser": dresser,
}


def mixed_family(rng: np.random.Generator) -> tuple[str, int | None]:
    """MπNets' mixture -> (family, which end is neutral: None, 0 start or 1 goal)."""
    u = rng.random()
    for fam, p in (
        ("cubby", 1 / 12),
        ("merged-cubby", 1 / 12),
        ("dresser", 1 / 6),
        ("tabletop", 1 / 6),
    ):
        if u < p:
            return fam, None
        u -= p
    fam = FAMILIES[int(rng.integers(4))]
    return fam, int(rng.integers(2))


def sample_problem(
    cfg: PandaSceneConfig, rng: np.random.Generator, pid: str, solvable=None
) -> Problem:
    """One problem from ``rng``; ``solvable(problem) -> bool`` may veto it (redrawn)."""
    from cdmp.robots.panda.ik import solve
    from cdmp.robots.panda.kinematics import LOWER, NEUTRAL, UPPER
    from cdmp.robots.panda.robot import Panda

    robot = Panda()
    fam, neutral = (cfg.family, None) if cfg.family != "mixed" else mixed_family(rng)
    for _ in range(cfg.max_tries):
        obs, samplers = BUILDERS[fam](rng)
        checker = robot.bind(obs)
        ends = []
        for k in range(2):
            if neutral == k:
                q = np.clip(NEUTRAL + rng.normal(0, cfg.neutral_noise, 7), LOWER, UPPER)
                ends.append(q if checker.states_valid(q[None])[0] else None)
                continue
            for _pose_try in range(cfg.poses_per_end):
                sols = solve(samplers[k](rng), rng, seeds=cfg.ik_seeds, accept=checker.states_valid)
                if len(sols):
                    break
            ends.append(sols[int(rng.integers(len(sols)))] if len(sols) else None)
            if ends[-1] is None:
                break
        if (
            any(e is None for e in ends)
            or np.linalg.norm(ends[0] - ends[1]) < cfg.min_joint_distance
        ):
            continue
        tags = ["panda", fam] + (
            ["neutral-start" if neutral == 0 else "neutral-goal"] if neutral is not None else []
        )
        problem = Problem(pid, obs, ends[0].copy(), ends[1].copy(), tags=tags)
        if solvable is None or solvable(problem):
            return problem
    raise RuntimeError(f"{fam}: no problem found in {cfg.max_tries} tries")
