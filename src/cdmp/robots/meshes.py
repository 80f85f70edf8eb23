"""Exact collision of an arm's collision meshes (triangles, not hulls) with a scene's
primitives and with itself, by FCL (``python-fcl``): the truth a sphere model is measured
against, and the confirmation of what the spheres call colliding.

A description (:mod:`cdmp.robots.urdf`) gives each kept link its meshes (OBJ or STL files)
and primitives; the link frames come from its forward kinematics. A mesh is a surface: FCL
reports a collision when triangles touch or cross a primitive's volume (or another link's
triangles), so a link wholly inside a closed mesh of another is not seen (it never happens
between an arm's own links, whose meshes meet at joints).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cdmp.robots.urdf import ArmDescription, Geometry, fk
from cdmp.types import Cuboid, Cylinder, Obstacle, Sphere


@functools.cache
def read_mesh(path: str) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (V, 3), triangles (F, 3) int)`` of a Wavefront OBJ (polygons fanned) or
    an STL file (by trimesh, when the extension says so)."""
    if not path.lower().endswith(".obj"):
        import trimesh  # an optional extra: OBJ needs nothing

        m = trimesh.load(path, force="mesh")
        return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)
    v, f = [], []
    with open(path) as fh:
        for ln in fh:
            if ln.startswith("v "):
                v.append([float(t) for t in ln.split()[1:4]])
            elif ln.startswith("f "):
                idx = [int(t.split("/")[0]) for t in ln.split()[1:]]
                idx = [i - 1 if i > 0 else len(v) + i for i in idx]
                f += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]
    return np.array(v, float), np.array(f, np.int64)


def geometry_triangles(g: Geometry, segments: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """One collision element as triangles in its own frame (``g.origin`` not applied):
    ``(vertices (V, 3), triangles (F, 3))``. A mesh as its file holds it (scaled); a box
    exactly; a cylinder and a sphere as polyhedra that hold them (their faces at least the
    radius from the axis or centre), so a check of the triangles is conservative for the
    primitive."""
    if g.kind == "mesh":
        v, f = read_mesh(g.filename)
        return v * np.asarray(g.scale), f
    if g.kind == "box":
        h = np.asarray(g.size, float) / 2
        v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * h
        f = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
             [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]  # fmt: skip
        return v, np.array(f, np.int64)
    if g.kind == "cylinder":
        n = segments
        a = 2 * np.pi * np.arange(n) / n
        r = g.radius / np.cos(np.pi / n)  # the polygon's edges touch the circle
        ring = np.stack([r * np.cos(a), r * np.sin(a)], 1)
        z = g.length / 2
        v = np.concatenate([np.c_[ring, np.full(n, -z)], np.c_[ring, np.full(n, z)],
                            [[0, 0, -z], [0, 0, z]]])  # fmt: skip
        f = []
        for i in range(n):
            j = (i + 1) % n
            f += [[i, j, n + j], [i, n + j, n + i], [2 * n, j, i], [2 * n + 1, n + i, n + j]]
        return v, np.array(f, np.int64)
    if g.kind == "sphere":
        from scipy.spatial import ConvexHull

        # a Fibonacci sphere's hull, grown until its nearest face is the radius away
        k = np.arange(4 * segments * segments // 4 + 2) + 0.5
        phi, th = np.arccos(1 - 2 * k / len(k)), np.pi * (1 + 5**0.5) * k
        u = np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], 1)
        hull = ConvexHull(u)
        inner = float(-hull.equations[:, 3].max())  # the nearest face plane's distance
        return u * (g.radius / inner), np.asarray(hull.simplices, np.int64)
    raise ValueError(f"no triangles for {g.kind!r}")


def _fcl_geometry(g: Geometry):
    import fcl

    if g.kind == "mesh":
        v, f = read_mesh(g.filename)
        m = fcl.BVHModel()
        m.beginModel(len(v), len(f))
        m.addSubModel(v * np.asarray(g.scale), f)
        m.endModel()
        return m
    if g.kind == "sphere":
        return fcl.Sphere(g.radius)
    if g.kind == "box":
        return fcl.Box(*g.size)
    if g.kind == "cylinder":
        return fcl.Cylinder(g.radius, g.length)
    raise ValueError(f"no FCL geometry for {g.kind!r}")


def _obstacle(o: Obstacle):
    import fcl

    t = np.eye(4)
    t[:3, 3] = o.center
    if isinstance(o, Sphere):
        return fcl.Sphere(o.radius), t
    from cdmp.geometry.shapes3d import quat_to_matrix

    t[:3, :3] = quat_to_matrix(o.quaternion)
    if isinstance(o, Cuboid):
        return fcl.Box(*o.size), t
    if isinstance(o, Cylinder):
        return fcl.Cylinder(o.radius, o.height), t
    raise ValueError(f"not a 3D obstacle: {o.type}")


def _tf(t: np.ndarray):
    import fcl

    return fcl.Transform(t[:3, :3], t[:3, 3])


def _robot_part(desc: ArmDescription) -> tuple:
    """What :class:`MeshCollision` needs of the arm alone: ``(parts [(link, FCL geometry,
    link -> geometry (4, 4))], verts (V, 3) every link's mesh vertices in its frame,
    vstart (L + 1,) verts[vstart[l]:vstart[l + 1]], self_pairs [(part i, part j)])``."""
    parts = []
    per = [[] for _ in desc.links]
    for li, geoms in enumerate(desc.geometry):
        for g in geoms:
            parts.append((li, _fcl_geometry(g), g.origin))
            v = geometry_triangles(g)[0]
            per[li].append(v @ g.origin[:3, :3].T + g.origin[:3, 3])
    counts = [sum(len(v) for v in vs) for vs in per]
    vstart = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    verts = np.concatenate([v for vs in per for v in vs] or [np.zeros((0, 3))])
    checked = set(desc.self_pairs)
    self_pairs = [
        (i, j)
        for i in range(len(parts))
        for j in range(i + 1, len(parts))
        if (min(parts[i][0], parts[j][0]), max(parts[i][0], parts[j][0])) in checked
    ]
    return parts, verts, vstart, self_pairs


class MeshCollision:
    """An arm's meshes against a scene and itself, exactly (FCL).

    ``env_collides(q)``, ``self_collides(q)``, ``collides(q)``: one configuration ``(dof,)``;
    ``env_distance(q)``: the meshes' smallest distance to the scene (0 when touching)."""

    def __init__(self, desc: ArmDescription, obstacles: Sequence[Obstacle] = ()):
        import fcl

        self.fcl = fcl
        self.desc = desc
        # the arm's part is the same for every scene: made once per description (its mesh
        # files read and their BVHs built: 14 ms for the Panda), the geometries shared
        cache = desc.__dict__.setdefault("_mesh_collision_robot", [])
        if not cache:
            cache.append(_robot_part(desc))
        self.parts, self.verts, self.vstart, self.self_pairs = cache[0]
        self.objects = [fcl.CollisionObject(geom) for _, geom, _ in self.parts]
        self._part_link = np.array([li for li, _, _ in self.parts], dtype=np.int64)
        self._part_rot = np.array([o[:3, :3] for _, _, o in self.parts]).reshape(-1, 3, 3)
        self._part_pos = np.array([o[:3, 3] for _, _, o in self.parts]).reshape(-1, 3)
        self.set_scene(obstacles)

    def set_scene(self, obstacles: Sequence[Obstacle]) -> None:
        """The scene's primitives, in :class:`~cdmp.geometry.shapes3d.Scene3D`'s pack order
        (cuboids, cylinders, spheres), so that obstacle ids agree with the sphere kernels."""
        ordered = [o for t in (Cuboid, Cylinder, Sphere) for o in obstacles if isinstance(o, t)]
        if len(ordered) != len(obstacles):
            raise ValueError("not a 3D obstacle among the obstacles")
        self.scene = []
        for o in ordered:
            geom, t = _obstacle(o)
            self.scene.append(self.fcl.CollisionObject(geom, _tf(t)))
        self.link_parts = [
            [i for i, (li, _, _) in enumerate(self.parts) if li == lk]
            for lk in range(len(self.desc.links))
        ]

    def _place(self, q: np.ndarray) -> None:
        self.place(fk(self.desc, np.asarray(q, float)[None])[0])

    def place(self, frames: np.ndarray, links=None) -> None:
        """Put the links (all, or those in ``links``) at ``frames (L, 3|4, 4)`` (from any
        forward kinematics)."""
        fcl = self.fcl
        idx = (
            np.arange(len(self.parts))
            if links is None
            else np.array([i for lk in links for i in self.link_parts[lk]], dtype=np.int64)
        )
        if not len(idx):
            return
        f = frames[self._part_link[idx], :3, :]
        rot = np.einsum("nij,njk->nik", f[:, :, :3], self._part_rot[idx])
        pos = np.einsum("nij,nj->ni", f[:, :, :3], self._part_pos[idx]) + f[:, :, 3]
        for k, i in enumerate(idx):
            self.objects[i].setTransform(fcl.Transform(rot[k], pos[k]))

    def link_hits(self, link: int, obstacle: int, margin: float = 0.0) -> bool:
        """Placed link ``link``'s meshes touch (or come within ``margin`` of) obstacle
        ``obstacle`` (pack order)."""
        if margin > 0:
            return self.link_distance(link, obstacle) <= margin
        fcl, b = self.fcl, self.scene[obstacle]
        return any(
            fcl.collide(self.objects[i], b, fcl.CollisionRequest(), fcl.CollisionResult())
            for i in self.link_parts[link]
        )

    def link_distance(self, link: int, obstacle: int) -> float:
        """The distance between placed link ``link``'s meshes and obstacle ``obstacle`` (pack
        order); 0 or less when they touch."""
        fcl, b = self.fcl, self.scene[obstacle]
        return min(
            (fcl.distance(self.objects[i], b, fcl.DistanceRequest(), fcl.DistanceResult())
             for i in self.link_parts[link]),
            default=np.inf,
        )  # fmt: skip

    def links_distance(self, la: int, lb: int) -> float:
        """The distance between placed links ``la`` and ``lb``; 0 or less when they touch."""
        fcl = self.fcl
        return min(
            (fcl.distance(self.objects[i], self.objects[j], fcl.DistanceRequest(),
                          fcl.DistanceResult())
             for i in self.link_parts[la] for j in self.link_parts[lb]),
            default=np.inf,
        )  # fmt: skip

    def links_touch(self, la: int, lb: int) -> bool:
        """Placed links ``la`` and ``lb`` touch each other."""
        fcl = self.fcl
        req = fcl.CollisionRequest()
        return any(
            fcl.collide(self.objects[i], self.objects[j], req, fcl.CollisionResult())
            for i in self.link_parts[la]
            for j in self.link_parts[lb]
        )

    def env_collides(self, q: np.ndarray) -> bool:
        self._place(q)
        fcl = self.fcl
        req = fcl.CollisionRequest()
        for a in self.objects:
            for b in self.scene:
                if fcl.collide(a, b, req, fcl.CollisionResult()):
                    return True
        return False

    def self_collides(self, q: np.ndarray) -> bool:
        self._place(q)
        fcl = self.fcl
        req = fcl.CollisionRequest()
        return any(
            fcl.collide(self.objects[i], self.objects[j], req, fcl.CollisionResult())
            for i, j in self.self_pairs
        )

    def collides(self, q: np.ndarray) -> bool:
        return self.env_collides(q) or self.self_collides(q)

    def env_distance(self, q: np.ndarray) -> float:
        self._place(q)
        fcl = self.fcl
        best = np.inf
        for a in self.objects:
            for b in self.scene:
                best = min(best, fcl.distance(a, b, fcl.DistanceRequest(), fcl.DistanceResult()))
        return max(best, 0.0)


# --------------------------------------------------------------------------------------------
# certificates for link pairs that only two joints move against each other
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PairTable:
    """Exact distances between link ``a``'s and link ``b``'s meshes on a grid of the (at most
    two) joints between them: ``dist[i, j]`` at ``q[joints[0]] = lo[0] + i * step``, ...
    ``reach[k]``: how far (m) a point of ``b`` can move per radian of ``joints[k]``
    (a bound). A configuration whose distance on the nearest grid point exceeds what the
    joints' offsets from it can move ``b`` is free of that pair, exactly."""

    a: int
    b: int
    joints: tuple[int, ...]
    lo: np.ndarray
    step: float
    dist: np.ndarray
    reach: np.ndarray

    def certainly_free(self, q: np.ndarray) -> bool:
        x = (np.asarray(q)[list(self.joints)] - self.lo) / self.step
        i = np.clip(np.rint(x).astype(int), 0, np.array(self.dist.shape) - 1)
        moved = float(np.sum(self.reach * np.abs(x - i) * self.step))
        return float(self.dist[tuple(i)]) > moved


def save_pair_tables(path, tables: list[PairTable], step: float, fingerprint: str = "") -> None:
    """Write distance tables to ``path`` (``.npz``, atomically), with the description's
    ``fingerprint`` they were made for."""
    from cdmp.io import atomic_path

    arrays = {"fingerprint": np.array(fingerprint), "n": np.array(len(tables)),
              "step": np.array(step)}  # fmt: skip
    for k, t in enumerate(tables):
        arrays |= {f"pair{k}": np.array([t.a, t.b]), f"joints{k}": np.array(t.joints),
                   f"lo{k}": t.lo, f"dist{k}": t.dist.astype(np.float32),
                   f"reach{k}": t.reach}  # fmt: skip
    with atomic_path(path) as tmp:
        np.savez_compressed(tmp, **arrays)


def load_pair_tables(path, fingerprint: str | None = None) -> dict:
    """The tables of :func:`save_pair_tables` -> ``{(a, b): PairTable}``; none when they
    were made for another description than ``fingerprint`` (when given)."""
    z = np.load(path)
    made_for = str(z["fingerprint"]) if "fingerprint" in z.files else None
    if fingerprint is not None and made_for != fingerprint:
        return {}  # made for another description: no certificates, only exact checks
    out = {}
    for k in range(int(z["n"])):
        a, b = (int(v) for v in z[f"pair{k}"])
        out[(a, b)] = PairTable(a, b, tuple(int(v) for v in z[f"joints{k}"]), z[f"lo{k}"],
                                float(z["step"]), z[f"dist{k}"], z[f"reach{k}"])  # fmt: skip
    return out


def _path_joints(desc: ArmDescription, a: int, b: int) -> list[int] | None:
    """The planned joints that move ``b`` relative to ``a`` when ``a`` is an ancestor of ``b``
    (else None)."""
    joints, cur = [], b
    while cur != a:
        if cur < 0:
            return None
        if desc.joint[cur] >= 0:
            joints.append(int(desc.joint[cur]))
        cur = int(desc.parent[cur])
    return sorted(set(joints))


def pair_tables(desc: ArmDescription, step: float = 0.03, max_joints: int = 2, progress=None):
    """:class:`PairTable` for every checked self pair that at most ``max_joints`` joints move
    against each other (for the Panda: link5 against link7, the hand and the fingers)."""
    mc = MeshCollision(desc)
    out = []
    for a, b in desc.self_pairs:
        joints = _path_joints(desc, a, b)
        if joints is None or not joints or len(joints) > max_joints:
            continue
        lo, hi = desc.lower[joints], desc.upper[joints]
        axes = [np.arange(lo[k], hi[k] + step, step) for k in range(len(joints))]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(joints))
        q = np.tile((desc.lower + desc.upper) / 2, (len(grid), 1))
        q[:, joints] = grid
        frames = fk(desc, q)
        fcl = mc.fcl
        dist = np.empty(len(grid))
        reach = np.zeros(len(joints))
        vb = mc.verts[mc.vstart[b] : mc.vstart[b + 1]]
        for n in range(len(grid)):
            mc.place(frames[n], {a, b})
            d = np.inf
            for i in mc.link_parts[a]:
                for j in mc.link_parts[b]:
                    d = min(d, fcl.distance(mc.objects[i], mc.objects[j], fcl.DistanceRequest(),
                                            fcl.DistanceResult()))  # fmt: skip
            dist[n] = max(d, 0.0)
            pb = vb @ frames[n, b, :3, :3].T + frames[n, b, :3, 3]
            for k, jn in enumerate(joints):
                lk = int(np.nonzero(desc.joint == jn)[0][0])  # the link that joint turns
                o = frames[n, lk, :3, 3]
                reach[k] = max(reach[k], float(np.linalg.norm(pb - o, axis=1).max()))
            if progress:
                progress()
        shape = tuple(len(x) for x in axes)
        # what the grid's sampling of the reach may have missed, and FCL's tolerance
        out.append(PairTable(a, b, tuple(joints), lo, step, dist.reshape(shape) - 1e-4,
                             reach + 0.01))  # fmt: skip
    return out
