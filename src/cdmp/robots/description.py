"""Another arm's description, collision spheres and self-pair certificates, from its files
(:class:`ArmFiles`): the URDF (and optional SRDF) read by :mod:`cdmp.robots.urdf`; spheres
from a spherized URDF or fitted to the collision geometry (:mod:`cdmp.robots.fitting`); self
pairs without an SRDF as MoveIt's setup assistant makes them (:func:`default_pairs`);
distance tables for the pairs the spheres nearly always flag (:func:`pair_tables`). What
takes time (fitting, sampling, the tables) is made once per description and cached under
``$CDMP_CACHE`` (default ``~/.cache/cdmp``), keyed by a hash of the files' contents.

The robot itself, on the Panda's kernels, is :class:`cdmp.robots.arm.Arm`.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from cdmp.io import arm_files
from cdmp.robots.urdf import ArmDescription, load_arm

FIT_VERSION = 1  # bump when the fitter's output for the same description changes
# the fitter's settings for an arm (the Panda's shipped spheres use h = 3 mm as well)
FIT_GROWTH = 0.003  # m: each ball grown by this past its points (the surface grid is finer)
FIT_SURFACE = 0.002  # m: the surface sample spacing
SPHERE_SIZE = 0.05  # m of a link's longest extent per sphere (2 .. 12 per link)
# a link pair that touches in at least this share of random configurations is never checked
ALWAYS = 0.95
# self pairs whose spheres overlap in more than this share of random configurations get a
# distance table (when at most two joints move them against each other), on this grid (rad)
TABLE_SHARE = 0.2
TABLE_STEP = 0.03


@dataclass(frozen=True)
class ArmFiles:
    """Where an arm's description lies: ``urdf`` (absolute), ``srdf`` (optional: the link
    pairs whose self-collision is never checked, the planning group's chain), ``spheres``
    (optional: a spherized URDF; else spheres fitted to the URDF's collision geometry)."""

    urdf: str
    srdf: str | None = None
    spheres: str | None = None

    @classmethod
    def from_params(
        cls, params: dict, base: str | os.PathLike | None = None, source=None, prefix: str = ""
    ) -> ArmFiles:
        """``robot_params`` (``urdf``, ``srdf``, ``spheres``; relative paths from ``base``)
        -> the files, each checked to exist (:func:`cdmp.io.arm_files`); errors name
        ``source`` and the field."""
        return cls(**arm_files(params, base, source, prefix))

    def params(self) -> dict:
        """The ``robot_params`` naming these files."""
        return {k: v for k, v in (("urdf", self.urdf), ("srdf", self.srdf),
                                  ("spheres", self.spheres)) if v}  # fmt: skip


def cache_dir() -> Path:
    """Where fitted spheres and calibrated self pairs are kept (``$CDMP_CACHE``, default
    ``~/.cache/cdmp``)."""
    return Path(os.environ.get("CDMP_CACHE") or Path.home() / ".cache" / "cdmp")


def _geometry_key(desc: ArmDescription) -> str:
    """A hash of a description's kinematics and every collision element (mesh files by
    their bytes), so that a cache entry follows the files, not their names."""
    h = hashlib.sha256(desc.fingerprint().encode())
    h.update(f"fit{FIT_VERSION}".encode())
    for li, geoms in enumerate(desc.geometry):
        for g in geoms:
            h.update(f"{li}:{g.kind}:{g.scale}:{g.radius}:{g.size}:{g.length}".encode())
            h.update(np.round(g.origin, 9).tobytes())
            if g.filename:
                h.update(hashlib.sha256(Path(g.filename).read_bytes()).digest())
    return h.hexdigest()[:20]


def _cached(kind: str, key: str, make):
    """The JSON value cached as ``kind-key.json``, made (and written atomically) if absent."""
    from cdmp.io import atomic_write_text

    f = cache_dir() / f"{kind}-{key}.json"
    if f.is_file():
        try:
            return json.loads(f.read_text())
        except (OSError, ValueError):
            pass  # a damaged entry: made again
    value = make()
    try:
        f.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(str(f), json.dumps(value))
    except OSError:
        pass  # a read-only home: the value is still right, only not kept
    return value


def default_pairs(desc: ArmDescription, n: int = 300, seed: int = 0) -> list[tuple[int, int]]:
    """The self pairs of an arm without an SRDF: those of ``desc`` (non-adjacent links with
    geometry) less the pairs whose meshes (FCL) touch at the default configuration
    (mid-limits) or in at least :data:`ALWAYS` of ``n`` random configurations."""
    from cdmp.robots.meshes import MeshCollision
    from cdmp.robots.urdf import fk

    mc = MeshCollision(desc)
    rng = np.random.default_rng(seed)
    q = np.concatenate([((desc.lower + desc.upper) / 2)[None],
                        rng.uniform(desc.lower, desc.upper, (n, desc.dof))])  # fmt: skip
    frames = fk(desc, q)
    touch = np.zeros((len(q), len(desc.self_pairs)), dtype=bool)
    for i in range(len(q)):
        mc.place(frames[i])
        for k, (a, b) in enumerate(desc.self_pairs):
            touch[i, k] = mc.links_touch(a, b)
    keep = ~touch[0] & (touch[1:].mean(0) < ALWAYS)
    return [p for p, k in zip(desc.self_pairs, keep) if k]


@functools.cache
def arm_description(files: ArmFiles) -> ArmDescription:
    """The arm's description; without an SRDF its self pairs from :func:`default_pairs`
    (cached)."""
    d = load_arm(files.urdf, files.srdf)
    if files.srdf is None and d.self_pairs:
        pairs = _cached("self-pairs", _geometry_key(d), lambda: default_pairs(d))
        d = replace(d, self_pairs=tuple(tuple(p) for p in pairs))
    return d


def _link_vertices(desc: ArmDescription) -> list[np.ndarray | None]:
    """Per link, its collision elements' vertices in the link frame ``(V, 3)`` (primitives
    as their holding polyhedra), None for a link without geometry."""
    from cdmp.robots.meshes import geometry_triangles

    return [np.concatenate([geometry_triangles(g)[0] @ g.origin[:3, :3].T + g.origin[:3, 3]
                            for g in geoms]) if geoms else None
            for geoms in desc.geometry]  # fmt: skip


def sphere_counts(desc: ArmDescription, verts=None) -> list[int]:
    """Spheres per link: one per :data:`SPHERE_SIZE` of the link's longest extent, 2 .. 12
    (0 for a link without geometry); ``verts``: :func:`_link_vertices`, when at hand."""
    verts = _link_vertices(desc) if verts is None else verts
    return [0 if v is None else
            int(np.clip(np.ceil((v.max(0) - v.min(0)).max() / SPHERE_SIZE), 2, 12))
            for v in verts]  # fmt: skip


def fitted_spheres(desc: ArmDescription) -> tuple[np.ndarray, np.ndarray]:
    """cdmp's spheres for an arm, fitted to its collision geometry (cached) -> ``(link (S,),
    xyzr (S, 4))``, grouped by link."""
    from cdmp.robots.fitting import fit_mesh

    def make():
        verts = _link_vertices(desc)
        # the interior grid only shapes the clusters (the surface samples decide coverage)
        ext = max((float(v.max() - v.min()) for v in verts if v is not None), default=0.1)
        inner = float(np.clip(ext / 40, FIT_GROWTH, 0.02))
        return fit_mesh(desc, sphere_counts(desc, verts), FIT_GROWTH, 0, FIT_SURFACE, inner)

    per = _cached("spheres", _geometry_key(desc), make)
    link = np.array([li for li, s in enumerate(per) for _ in s], dtype=np.int64)
    xyzr = np.array([x for s in per for x in s], dtype=np.float64).reshape(-1, 4)
    return link, xyzr


def sphere_pairs(link: np.ndarray, link_pairs) -> np.ndarray:
    """Every sphere pair ``(P, 2)`` of the checked link pairs ``link_pairs``; ``link (S,)``:
    each sphere's link."""
    prs = [(a, b) for la, lb in link_pairs
           for a in np.nonzero(link == la)[0] for b in np.nonzero(link == lb)[0]]  # fmt: skip
    return np.array(prs, dtype=np.int64).reshape(-1, 2)


def sphere_set(files: ArmFiles) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """:func:`cdmp.robots.panda.collision.sphere_set` for an arm: ``(link, xyzr, self
    pairs, where they come from)``."""
    from cdmp.robots.urdf import spheres_from_urdf

    d = arm_description(files)
    if files.spheres:
        link, xyzr = spheres_from_urdf(d, files.spheres)
        src = f"{Path(files.spheres).name} (spherized URDF)"
    else:
        link, xyzr = fitted_spheres(d)
        src = f"fitted to {Path(files.urdf).name}'s collision geometry (cdmp's fitter)"
    return link, xyzr, sphere_pairs(link, d.self_pairs), src


def table_pairs(model, n: int = 500, seed: int = 0) -> list[tuple[int, int]]:
    """The self pairs of ``model`` (a :class:`~cdmp.robots.panda.collision.PandaModel`) whose
    spheres overlap in more than :data:`TABLE_SHARE` of ``n`` random configurations and that
    at most two joints move against each other: where a distance table pays."""
    from cdmp.robots.meshes import _path_joints

    d = model.description
    q = np.random.default_rng(seed).uniform(d.lower, d.upper, (n, d.dof))
    w, r = model.centres_np(q), model.s_local[:, 3]
    out = []
    for la, lb in d.self_pairs:
        joints = _path_joints(d, la, lb)
        if joints is None or not 0 < len(joints) <= 2:
            continue
        a, b = np.nonzero(model.s_link == la)[0], np.nonzero(model.s_link == lb)[0]
        gap = np.linalg.norm(w[:, a, None] - w[:, None, b], axis=-1) - r[a][:, None] - r[b]
        if (gap.min(axis=(1, 2)) < 0).mean() > TABLE_SHARE:
            out.append((la, lb))
    return out


def pair_tables(model) -> dict:
    """Distance certificates (:func:`cdmp.robots.meshes.pair_tables`) for an arm's
    :func:`table_pairs`, made once (FCL on a 0.03 rad grid: about 10 s a pair) and cached
    -> ``{(a, b): PairTable}``."""
    from cdmp.robots.meshes import load_pair_tables, save_pair_tables
    from cdmp.robots.meshes import pair_tables as make_tables

    d = model.description
    f = cache_dir() / f"pair-tables-v2-{_geometry_key(d)}-{model.fingerprint()}.npz"
    if not f.is_file():
        pairs = table_pairs(model)
        tabs = make_tables(replace(d, self_pairs=tuple(pairs)), TABLE_STEP) if pairs else []
        try:
            save_pair_tables(f, tabs, TABLE_STEP, d.fingerprint())
        except OSError:  # a read-only home: used now, made again next time
            return {(t.a, t.b): t for t in tabs}
    return load_pair_tables(f, d.fingerprint())
