"""The Panda's collision spheres, fitted to the convex hulls of the URDF's collision meshes.

robofin's sphere table (the MπNets authors') does not install here (``ikfast-pybind`` fails to
build), so cdmp fits its own: each link's hull is filled with points on a grid (spacing ``h``)
plus its vertices and points on its faces, the points are split into ``k`` clusters (k-means,
seeded), and each cluster gets the smallest ball about its mean that holds all its points,
grown by ``h`` so that the hull between the points is covered too. pybullet collides the same
hulls, so the model is conservative against it by construction; ``benchmarks/panda_spheres.py``
measures it (tests/robots/test_panda.py on a small sample).

``python -m cdmp.robots.panda.spheres [moveit|legacy]`` refits and rewrites the asset.
"""

from __future__ import annotations

import functools
import json
from importlib import resources

import numpy as np

from cdmp.robots import fitting
from cdmp.robots.fitting import surface_grid, winding_numbers  # noqa: F401 (shared)
from cdmp.robots.panda.kinematics import DEFAULT_DESCRIPTION, LINKS, chain

# spheres per link (link0 .. link7, hand, left finger, right finger)
COUNTS = (4, 5, 5, 5, 5, 8, 5, 4, 6, 2, 2)
ASSET = "panda-spheres.json"


def obj_vertices(path: str) -> np.ndarray:
    """The ``v x y z`` lines of a Wavefront OBJ file -> ``(V, 3)``."""
    with open(path) as f:
        return np.array([[float(t) for t in ln.split()[1:4]] for ln in f if ln.startswith("v ")])


def link_hulls(which: str = DEFAULT_DESCRIPTION):
    """Per link: its collision mesh's convex hull in the link frame (scipy ``ConvexHull``)."""
    from scipy.spatial import ConvexHull

    ch = chain(which)
    out = []
    for li in range(len(LINKS)):
        v = obj_vertices(ch.mesh[li])
        v = v @ ch.mesh_origin[li][:3, :3].T + ch.mesh_origin[li][:3, 3]
        out.append(ConvexHull(v))
    return out


def hull_surface_points(hull, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points on the hull's faces, uniformly by area -> ``(n, 3)``."""
    tri = hull.points[hull.simplices]  # (F, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    f = rng.choice(len(tri), size=n, p=area / area.sum())
    u, v = rng.random((2, n))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[f]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def fit(
    h: float = 0.004, seed: int = 0, which: str = DEFAULT_DESCRIPTION, counts=COUNTS
) -> list[list[list[float]]]:
    """Per link ``[[x, y, z, r], ...]`` in the link frame, ``counts[l]`` balls covering link
    ``l``'s hull (so the mesh inside it too, to within ``h``)."""
    from scipy.cluster.vq import kmeans2

    rng = np.random.default_rng(seed)
    out = []
    for hull, k in zip(link_hulls(which), counts):
        lo, hi = hull.points.min(0), hull.points.max(0)
        g = np.stack(np.meshgrid(*[np.arange(a, b + h, h) for a, b in zip(lo, hi)]), -1)
        g = g.reshape(-1, 3)
        inside = (g @ hull.equations[:, :3].T + hull.equations[:, 3] <= 0).all(axis=1)
        pts = np.concatenate(
            [g[inside], hull.points[hull.vertices], hull_surface_points(hull, 20000, rng)]
        )
        centres, lab = kmeans2(pts, k, seed=int(rng.integers(2**31)), minit="++")
        spheres = []
        for c in range(k):
            p = pts[lab == c]
            if not len(p):
                continue
            m = p.mean(0)
            spheres.append([*m.tolist(), float(np.linalg.norm(p - m, axis=1).max() + h)])
        out.append(spheres)
    return out


def fit_mesh(
    h: float = 0.003, seed: int = 0, which: str = "moveit", counts=COUNTS, surface: float = 0.002
) -> list[list[list[float]]]:
    """:func:`cdmp.robots.fitting.fit_mesh` for a Panda description (``counts`` per link)."""
    from cdmp.robots.panda.kinematics import description

    return fitting.fit_mesh(description(which), counts, h, seed, surface)


def self_pairs(
    link: np.ndarray, xyzr: np.ndarray, n: int = 5000, seed: int = 0, slack: float = 0.05
) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Self-collision sphere pairs ``(P, 2)``, calibrated on ``n`` random configurations
    against pybullet's mesh model (as MoveIt's setup assistant disables link pairs):
    link pairs that are parent and child, or never touch in the sample, are not checked;
    for the others, sphere pairs that overlap in more than ``slack`` of the configurations
    where the meshes of their links are apart are dropped (they sit at the shared joint).
    -> ``(pairs, checked link pairs)``."""
    from cdmp.robots.panda.bullet import MeshChecker
    from cdmp.robots.panda.kinematics import LOWER, UPPER, fk_numpy

    ch = chain()
    q = np.random.default_rng(seed).uniform(LOWER, UPPER, (n, 7))
    mc = MeshChecker()
    touching = [mc.self_pairs(x) for x in q]
    mc.close()
    f = fk_numpy(q, ch)[:, link]
    w = np.einsum("nsij,sj->nsi", f[:, :, :3, :3], xyzr[:, :3]) + f[:, :, :3, 3]
    out, links = [], set()
    for la in range(len(LINKS)):
        for lb in range(la + 1, len(LINKS)):
            if ch.parent[la] == lb or ch.parent[lb] == la:
                continue
            hit = np.array([(la, lb) in t for t in touching])
            if not hit.any():
                continue
            links.add((la, lb))
            for a in np.nonzero(link == la)[0]:
                for b in np.nonzero(link == lb)[0]:
                    gap = np.linalg.norm(w[:, a] - w[:, b], axis=1) - xyzr[a, 3] - xyzr[b, 3]
                    if (gap[~hit] < 0).mean() <= slack:
                        out.append((int(a), int(b)))
    return np.array(out, dtype=np.int64).reshape(-1, 2), sorted(links)


@functools.cache
def spheres() -> tuple[np.ndarray, np.ndarray]:
    """The shipped spheres: ``(link (S,) int, xyzr (S, 4))`` in the link frames."""
    data = json.loads((resources.files("cdmp") / "assets" / ASSET).read_text())
    link, xyzr = [], []
    for li, name in enumerate(LINKS):
        for s in data["links"][name]:
            link.append(li)
            xyzr.append(s)
    return np.array(link), np.array(xyzr, dtype=np.float64)


@functools.cache
def pairs() -> np.ndarray:
    """The shipped self-collision sphere pairs ``(P, 2)`` (indices into :func:`spheres`)."""
    data = json.loads((resources.files("cdmp") / "assets" / ASSET).read_text())
    return np.array(data["self_pairs"], dtype=np.int64).reshape(-1, 2)


FITTED = "spheres-fitted.json"  # beside the MoveIt description (assets/robots/panda/)


def write_fitted(which: str = "moveit", h: float = 0.003, seed: int = 0) -> str:
    """Fit spheres to a description's meshes and write them beside it (the MoveIt one) or as
    the legacy asset. The legacy asset also calibrates its self pairs on pybullet's meshes;
    the MoveIt one takes the SRDF's link pairs (``collision.sphere_set``)."""
    from cdmp.io import atomic_write_text
    from cdmp.robots.panda.kinematics import asset_dir, description

    links = fit(h=h, seed=seed, which=which) if which == "legacy" else fit_mesh(h, seed, which)

    lk = description(which).links
    data = {
        "format": "cdmp.spheres/v1",
        "robot": "panda",
        "description": which,
        "source": f"fitted to the {which} description's collision meshes (cdmp.robots.panda."
        f"spheres.{'fit' if which == 'legacy' else 'fit_mesh'}, h = {h}, seed {seed}): each "
        f"{'hull' if which == 'legacy' else 'mesh'} covered",
        "links": {name: s for name, s in zip(lk, links)},
    }
    if which == "legacy":
        link = np.array([li for li, s in enumerate(links) for _ in s])
        xyzr = np.array([x for s in links for x in s])
        prs, links_checked = self_pairs(link, xyzr)
        data["self_pairs"] = prs.tolist()
        data["self_link_pairs"] = [[lk[a], lk[b]] for a, b in links_checked]
        path = resources.files("cdmp") / "assets" / ASSET
    else:
        path = asset_dir() / FITTED
    atomic_write_text(str(path), json.dumps(data, indent=1))
    return f"wrote {sum(map(len, links))} spheres to {path}"


def write_pair_tables(step: float = 0.03) -> str:
    """The MoveIt description's self-pair distance certificates (``pair-tables.npz``)."""
    from cdmp.robots.meshes import pair_tables, save_pair_tables
    from cdmp.robots.panda.kinematics import asset_dir, description

    d = description("moveit")
    tabs = pair_tables(d, step)
    path = asset_dir() / "pair-tables.npz"
    save_pair_tables(path, tabs, step, d.fingerprint())
    return f"wrote {len(tabs)} pair tables (step {step} rad) to {path}"


def main() -> None:
    import sys

    which = sys.argv[1] if len(sys.argv) > 1 else "moveit"
    print(write_fitted(which))
    if which == "moveit":
        print(write_pair_tables())


if __name__ == "__main__":
    main()
