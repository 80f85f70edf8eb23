"""A serial arm read from its robot description: a URDF (revolute, continuous, prismatic,
fixed and mimic joints, limits, collision geometry) and optionally an SRDF (the planning
group's chain, the link pairs whose self-collision is never checked).

The description becomes a compact chain over the links that matter: the root, every link
moved by a joint, and every link with collision geometry; links fixed to their parent without
geometry (``panda_link8``, ``panda_grasptarget``) are folded into it, and so is a joint that
is held at a value (a gripper outside the planning group). Arrays, with ``L`` kept links:

- ``parent (L,)``: the kept link it hangs from (-1: the root);
- ``origin (L, 4, 4)``: parent frame -> link frame with the joint at zero (folded transforms
  and held joints included);
- ``kind (L,)``: :data:`FIXED`, :data:`REVOLUTE_Z` (about the frame's z: the fast path),
  :data:`REVOLUTE` (about ``axis``) or :data:`PRISMATIC` (along ``axis``);
- ``joint (L,)``: the planned joint (0 .. dof - 1) that drives it, -1 if none;
  ``scale, offset (L,)``: the joint value is ``scale * q[joint] + offset`` (a mimic joint).

Errors name the file and the element.
"""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cdmp.io import InputError

FIXED, REVOLUTE_Z, REVOLUTE, PRISMATIC = 0, 1, 2, 3


@dataclass(frozen=True)
class Geometry:
    """One collision element in its kept link's frame: ``kind`` ``mesh`` (``filename``,
    ``scale (3,)``), ``sphere`` (``radius``), ``box`` (``size (3,)``) or ``cylinder``
    (``radius``, ``length``); ``origin (4, 4)``: link frame -> element frame."""

    kind: str
    origin: np.ndarray
    filename: str | None = None
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    radius: float = 0.0
    size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    length: float = 0.0


@dataclass(frozen=True)
class ArmDescription:
    """A serial arm (see the module's docstring for the chain arrays)."""

    name: str
    links: tuple[str, ...]  # kept links, parents first
    joints: tuple[str, ...]  # planned joints, in chain order
    lower: np.ndarray  # (dof,)
    upper: np.ndarray  # (dof,)
    velocity: np.ndarray  # (dof,) rad/s or m/s (inf where the URDF gives none)
    parent: np.ndarray
    origin: np.ndarray
    kind: np.ndarray
    axis: np.ndarray  # (L, 3) unit
    joint: np.ndarray
    scale: np.ndarray
    offset: np.ndarray
    geometry: tuple[tuple[Geometry, ...], ...]  # per kept link
    self_pairs: tuple[tuple[int, int], ...]  # kept link pairs whose self-collision counts
    represent: dict  # every URDF link -> (kept link id, (4, 4) kept frame -> that link)
    source: str  # where it was read from

    @property
    def dof(self) -> int:
        return len(self.joints)

    def __getstate__(self) -> dict:
        # what is made from the description and kept on it (the exact check's FCL geometry:
        # not picklable) stays behind; a worker makes its own
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_")}

    def fingerprint(self) -> str:
        """A short hash of everything that decides kinematics, limits and self-collision."""
        h = hashlib.sha256()
        for a in (self.lower, self.upper, self.parent, self.origin, self.kind, self.axis,
                  self.joint, self.scale, self.offset):  # fmt: skip
            h.update(np.ascontiguousarray(np.round(np.asarray(a, float), 9)).tobytes())
        h.update(repr(self.self_pairs).encode())
        return h.hexdigest()[:16]


def _floats(path, el, attr: str, n: int, default: str) -> np.ndarray:
    text = el.get(attr, default) if el is not None else default
    try:
        v = np.array([float(t) for t in text.split()])
    except ValueError:
        v = np.array([])
    if len(v) != n or not np.all(np.isfinite(v)):
        raise InputError(path, f"expected {n} numbers, got {text!r}", field=f"{el.tag}.{attr}")
    return v


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _origin(path, el) -> np.ndarray:
    t = np.eye(4)
    o = el.find("origin") if el is not None else None
    if o is not None:
        t[:3, :3] = _rpy(*_floats(path, o, "rpy", 3, "0 0 0"))
        t[:3, 3] = _floats(path, o, "xyz", 3, "0 0 0")
    return t


def joint_motion(kind: int, axis: np.ndarray, value):
    """The motion of a joint of ``kind`` about/along ``axis`` by ``value`` (a number:
    ``(4, 4)``; an array ``(N,)``: ``(N, 4, 4)``)."""
    v = np.asarray(value, dtype=np.float64)
    t = np.broadcast_to(np.eye(4), v.shape + (4, 4)).copy()
    if kind == REVOLUTE_Z:  # the common case, exactly as a rotation about z is written
        c, s = np.cos(v), np.sin(v)
        t[..., 0, 0], t[..., 0, 1], t[..., 1, 0], t[..., 1, 1] = c, -s, s, c
    elif kind == REVOLUTE:
        a = axis / np.linalg.norm(axis)
        k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        s, c = np.sin(v)[..., None, None], np.cos(v)[..., None, None]
        t[..., :3, :3] = np.eye(3) + s * k + (1 - c) * (k @ k)
    elif kind == PRISMATIC:
        t[..., :3, 3] = v[..., None] * axis
    return t


def _geometry(path, link, frame: np.ndarray, base: Path) -> list[Geometry]:
    out = []
    for k, col in enumerate(link.findall("collision")):
        g = col.find("geometry")
        shape = g[0] if g is not None and len(g) else None
        field = f"link[{link.get('name')}].collision[{k}]"
        if shape is None:
            raise InputError(path, "no geometry", field=field)
        o = frame @ _origin(path, col)
        if shape.tag == "mesh":
            fn = shape.get("filename", "")
            fn = fn.split("://", 1)[-1]
            f = base / fn
            if not f.exists():  # package://pkg/meshes/... : the part after the package name
                alt = base / fn.split("/", 1)[-1] if "/" in fn else f
                f = alt if alt.exists() else f
            if not f.exists():
                raise InputError(path, f"mesh file {fn!r} not found beside the URDF", field=field)
            scale = tuple(_floats(path, shape, "scale", 3, "1 1 1"))
            out.append(Geometry("mesh", o, filename=str(f), scale=scale))
        elif shape.tag == "sphere":
            out.append(
                Geometry("sphere", o, radius=float(_floats(path, shape, "radius", 1, "")[0]))
            )
        elif shape.tag == "box":
            out.append(Geometry("box", o, size=tuple(_floats(path, shape, "size", 3, ""))))
        elif shape.tag == "cylinder":
            r = float(_floats(path, shape, "radius", 1, "")[0])
            ln = float(_floats(path, shape, "length", 1, "")[0])
            out.append(Geometry("cylinder", o, radius=r, length=ln))
        else:
            raise InputError(path, f"unsupported collision geometry {shape.tag!r}", field=field)
    return out


def _srdf(path: Path | None, chain_links: list[str]):
    """-> (planning chain ``(base, tip)`` or None, disabled link pairs)."""
    if path is None:
        return None, set()
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as e:
        raise InputError(path, f"not a readable SRDF ({e})") from None
    group = None
    for g in root.findall("group"):
        c = g.find("chain")
        if c is not None:
            group = (c.get("base_link"), c.get("tip_link"))
            break
    off = set()
    for d in root.findall("disable_collisions"):
        a, b = d.get("link1"), d.get("link2")
        if a and b:
            off.add(frozenset((a, b)))
    return group, off


def load_arm(
    urdf: str | Path,
    srdf: str | Path | None = None,
    held: dict[str, float] | None = None,
    name: str | None = None,
    planned_joints: list[str] | None = None,
    soft_limits: bool = False,
) -> ArmDescription:
    """Read a serial arm. The planned joints are ``planned_joints``, else those on the SRDF's first
    chain group, else all movable, non-mimic joints; every other movable joint is held at
    ``held[name]`` (default 0, clipped into its limits) and folded into the chain. Joint
    limits are the ``<limit>``'s; with ``soft_limits``, narrowed to a
    ``<safety_controller>``'s soft limits where there is one."""
    path = Path(urdf)
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as e:
        raise InputError(path, f"not a readable URDF ({e})") from None
    if root.tag != "robot":
        raise InputError(path, f"root element is {root.tag!r}, not 'robot'", field="robot")
    held = dict(held or {})
    links = {lk.get("name"): lk for lk in root.findall("link")}
    joints = {}
    by_child = {}
    for k, j in enumerate(root.findall("joint")):
        field = f"joint[{j.get('name') or k}]"
        p, c = j.find("parent"), j.find("child")
        if p is None or c is None or p.get("link") not in links or c.get("link") not in links:
            raise InputError(path, "parent or child link missing or unknown", field=field)
        if c.get("link") in by_child:
            raise InputError(path, "a link with two parent joints: not a tree", field=field)
        joints[j.get("name")] = j
        by_child[c.get("link")] = j
    roots = [n for n in links if n not in by_child]
    if len(roots) != 1:
        raise InputError(path, f"expected one root link, found {roots}", field="link")
    # links in chain order (parents first)
    order, stack = [], [roots[0]]
    children: dict[str, list[str]] = {}
    for c, j in by_child.items():
        children.setdefault(j.find("parent").get("link"), []).append(c)
    while stack:
        n = stack.pop(0)
        order.append(n)
        stack = sorted(children.get(n, [])) + stack

    def movable(j) -> bool:
        return j.get("type") in ("revolute", "continuous", "prismatic")

    group, disabled = _srdf(Path(srdf) if srdf else None, order)
    if planned_joints is not None:
        planned = list(planned_joints)
        for n in planned:
            if n not in joints or not movable(joints[n]):
                raise InputError(path, f"{n!r} is not a movable joint", field="joint")
    elif group is not None:
        base, tip = group
        if tip not in links or base not in links:
            raise InputError(srdf, f"chain {base!r} -> {tip!r} names unknown links", field="group")
        path_links, cur = [], tip
        while cur != base:
            if cur not in by_child:
                raise InputError(srdf, f"{tip!r} does not hang from {base!r}", field="group")
            path_links.append(cur)
            cur = by_child[cur].find("parent").get("link")
        planned = [by_child[lk].get("name") for lk in reversed(path_links)]
        planned = [n for n in planned if movable(joints[n]) and joints[n].find("mimic") is None]
    else:
        planned = [
            by_child[lk].get("name")
            for lk in order
            if lk in by_child and movable(by_child[lk]) and by_child[lk].find("mimic") is None
        ]
    if not planned:
        raise InputError(path, "no movable joint to plan for", field="joint")

    def limits(j):
        lim = j.find("limit")
        if j.get("type") == "continuous":
            return -np.pi, np.pi, float(lim.get("velocity", "inf")) if lim is not None else np.inf
        if lim is None or lim.get("lower") is None or lim.get("upper") is None:
            raise InputError(path, "a movable joint needs <limit lower upper>",
                             field=f"joint[{j.get('name')}].limit")  # fmt: skip
        lo, hi = float(lim.get("lower")), float(lim.get("upper"))
        safety = j.find("safety_controller")
        if soft_limits and safety is not None:  # the soft limits, where inside the hard ones
            lo = max(lo, float(safety.get("soft_lower_limit", lo)))
            hi = min(hi, float(safety.get("soft_upper_limit", hi)))
        if not lo < hi:
            raise InputError(path, f"lower {lo} >= upper {hi}", field=f"joint[{j.get('name')}]")
        return lo, hi, float(lim.get("velocity", "inf"))

    lim = [limits(joints[n]) for n in planned]
    # the kept links and the transform from each URDF link to its kept representative
    kept: list[str] = []
    represent: dict[str, tuple[int, np.ndarray]] = {}
    parent, origin, kind, axis, jidx, scale, offset = [], [], [], [], [], [], []
    for lk in order:
        j = by_child.get(lk)
        if j is None:  # the root
            represent[lk] = (0, np.eye(4))
            kept.append(lk)
            parent.append(-1)
            origin.append(np.eye(4))
            kind.append(FIXED)
            axis.append(np.array([0.0, 0.0, 1.0]))
            jidx.append(-1)
            scale.append(1.0)
            offset.append(0.0)
            continue
        par_id, par_frame = represent[j.find("parent").get("link")]
        t = par_frame @ _origin(path, j)
        ax = (
            _floats(path, j.find("axis"), "xyz", 3, "1 0 0")
            if j.find("axis") is not None
            else np.array([1.0, 0.0, 0.0])
        )  # noqa: E501
        if movable(j) and np.linalg.norm(ax) < 1e-12:
            raise InputError(path, "zero axis", field=f"joint[{j.get('name')}].axis")
        ax = ax / max(np.linalg.norm(ax), 1e-12)
        jt = j.get("type")
        k = FIXED
        if jt in ("revolute", "continuous"):
            k = REVOLUTE_Z if np.allclose(ax, [0, 0, 1]) else REVOLUTE
        elif jt == "prismatic":
            k = PRISMATIC
        drive, sc, off = -1, 1.0, 0.0
        if k != FIXED:
            name_j = j.get("name")
            mim = j.find("mimic")
            if mim is not None:
                src = mim.get("joint")
                sc, off = float(mim.get("multiplier", 1)), float(mim.get("offset", 0))
                if src in planned:
                    drive = planned.index(src)
                else:
                    off = sc * held.get(src, 0.0) + off
            elif name_j in planned:
                drive = planned.index(name_j)
            else:  # held at a value, clipped into its limits
                lo, hi, _ = limits(j) if j.get("type") != "continuous" else (-np.pi, np.pi, 0)
                off = float(np.clip(held.get(name_j, 0.0), lo, hi))
        has_geom = links[lk].find("collision") is not None
        if drive < 0:  # nothing moves it: fold it into its parent
            t = t @ joint_motion(k, ax, off) if k != FIXED else t
            if not has_geom:
                represent[lk] = (par_id, t)
                continue
            k, off = FIXED, 0.0
        represent[lk] = (len(kept), np.eye(4))
        kept.append(lk)
        parent.append(par_id)
        origin.append(t)
        kind.append(k)
        axis.append(ax)
        jidx.append(drive)
        scale.append(sc)
        offset.append(off)
    geometry: list[list[Geometry]] = [[] for _ in kept]
    for lk, (rid, frame) in represent.items():
        geometry[rid] += _geometry(path, links[lk], frame, path.parent)
    # self-collision: kept link pairs with geometry, not adjacent, not disabled by the SRDF
    off_ids = set()
    for pair in disabled:
        a, b = tuple(pair) if len(pair) == 2 else (next(iter(pair)),) * 2
        if a in represent and b in represent:
            off_ids.add(frozenset((represent[a][0], represent[b][0])))
    pairs = []
    for a in range(len(kept)):
        for b in range(a + 1, len(kept)):
            if not geometry[a] or not geometry[b] or parent[b] == a or parent[a] == b:
                continue
            if frozenset((a, b)) not in off_ids:
                pairs.append((a, b))
    return ArmDescription(
        name=name or root.get("name") or path.stem,
        links=tuple(kept),
        joints=tuple(planned),
        lower=np.array([v[0] for v in lim]),
        upper=np.array([v[1] for v in lim]),
        velocity=np.array([v[2] for v in lim]),
        parent=np.array(parent, dtype=np.int64),
        origin=np.array(origin),
        kind=np.array(kind, dtype=np.int64),
        axis=np.array(axis),
        joint=np.array(jidx, dtype=np.int64),
        scale=np.array(scale),
        offset=np.array(offset),
        geometry=tuple(tuple(g) for g in geometry),
        self_pairs=tuple(pairs),
        represent=represent,
        source=str(path),
    )


def fk(desc, q: np.ndarray) -> np.ndarray:
    """Reference forward kinematics: ``q (N, dof)`` -> kept link frames ``(N, L, 4, 4)``.
    ``desc``: an :class:`ArmDescription` or anything with its chain arrays (``parent``,
    ``origin``, ``joint``, ``kind``, ``axis``, ``scale``, ``offset``)."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, int(np.max(desc.joint)) + 1)
    n, L = len(q), len(desc.parent)
    out = np.empty((n, L, 4, 4))
    for li in range(L):
        par = desc.parent[li]
        t = (out[:, par] if par >= 0 else np.eye(4)[None]) @ desc.origin[li]
        if desc.joint[li] >= 0:
            v = desc.scale[li] * q[:, desc.joint[li]] + desc.offset[li]
            t = t @ joint_motion(int(desc.kind[li]), desc.axis[li], v)
        out[:, li] = t
    return out


def spheres_from_urdf(desc: ArmDescription, spherized: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """The collision spheres of a spherized URDF (its collision geometry all spheres, on the
    same links as ``desc``: the form VAMP and cuRobo ship) in ``desc``'s kept link frames ->
    ``(link (S,), xyzr (S, 4))``, grouped by link."""
    other = load_arm(spherized, held=None)
    link, xyzr = [], []
    for li, name in enumerate(other.links):
        for g in other.geometry[li]:
            if g.kind != "sphere":
                raise InputError(spherized, f"{g.kind} geometry in a spherized URDF",
                                 field=f"link[{name}].collision")  # fmt: skip
            if name not in desc.represent:
                raise InputError(spherized, f"link {name!r} is not in the robot's URDF",
                                 field=f"link[{name}]")  # fmt: skip
            rid, frame = desc.represent[name]
            c = frame @ np.append(g.origin[:3, 3], 1.0)
            link.append(rid)
            xyzr.append([*c[:3], g.radius])
    link_a = np.array(link, dtype=np.int64)
    order = np.argsort(link_a, kind="stable")
    return link_a[order], np.array(xyzr, dtype=np.float64).reshape(-1, 4)[order]
