"""Points on 3D surfaces: the even grid's promise, checked against dense random points."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from cdmp.geometry.sampling3d import _on_surface, surface_grid
from cdmp.geometry.shapes3d import Scene3D, sdf_np
from cdmp.types import Cuboid, Cylinder, Sphere

SHAPES = [
    Cuboid((0.3, -0.2, 0.4), (0.5, 0.07, 0.33), (0.9, 0.1, -0.3, 0.2)),
    Cuboid((0.0, 0.0, -0.08), (3.0, 3.0, 0.02), (1.0, 0.0, 0.0, 0.0)),
    Cylinder((0.5, 0.1, 0.2), 0.15, 0.06, (0.8, 0.0, 0.6, 0.0)),
    Cylinder((0.1, 0.5, 0.3), 0.03, 0.4, (1.0, 0.0, 0.0, 0.0)),
    Sphere((0.2, 0.2, 0.6), 0.11),
]


@pytest.mark.parametrize("spacing", [0.02, 0.05])
@pytest.mark.parametrize("shape", SHAPES, ids=lambda o: o.type)
def test_no_surface_point_is_farther_than_spacing_over_root_two(shape, spacing):
    g = np.random.default_rng(0)
    grid = surface_grid([shape], spacing)
    on = sdf_np(Scene3D.from_obstacles([shape]), grid)
    assert np.abs(on).max() < 1e-9  # the grid lies on the surface
    x = _on_surface(shape, 50000, g)
    d, _ = cKDTree(grid).query(x)
    assert d.max() <= spacing / np.sqrt(2) + 1e-9
    # and is not wastefully dense: about one point per spacing^2 of area
    area = {"cuboid": lambda o: 2 * (o.size[0] * o.size[1] + o.size[1] * o.size[2]
                                     + o.size[0] * o.size[2]),
            "cylinder": lambda o: 2 * np.pi * o.radius * (o.radius + o.height),
            "sphere": lambda o: 4 * np.pi * o.radius**2}[shape.type](shape)  # fmt: skip
    assert len(grid) < 3 * area / spacing**2 + 50


@pytest.mark.parametrize("spacing", [0.02, 0.04])
def test_a_ball_touching_an_obstacle_has_a_grid_point_within_radius_plus_its_margin(spacing):
    """GridCover's promise at its limit: balls that just touch a shape (centre outside at
    distance r, or inside at depth r; radii 2-9 cm, near faces, edges, corners, rims) each
    have a grid point within r + margin(r); among boxes, for a 5 cm ball, the plain bound
    rho is about twice that or more."""
    from cdmp.geometry.sampling3d import GridCover

    g = np.random.default_rng(1)
    worst = 0.0
    for shape in SHAPES:
        grid = surface_grid([shape], spacing)
        tree = cKDTree(grid)
        scene = Scene3D.from_obstacles([shape])
        lo, hi = grid.min(axis=0) - 0.1, grid.max(axis=0) + 0.1
        c = g.uniform(lo, hi, (400000, 3))
        d = sdf_np(scene, c)
        r = np.abs(d)
        keep = (r >= 0.02) & (r <= 0.09)
        c, r = c[keep], r[keep]
        cover = GridCover.of([shape], spacing)
        m = cover.margins(r)
        near, _ = tree.query(c)
        assert (near <= r + m + 1e-9).all(), shape.type
        worst = max(worst, float((near - r).max()))
        if shape.type == "cuboid":  # flat faces: far less than the plain bound
            assert cover.margins(np.array([0.05]))[0] < 0.55 * cover.rho
    assert worst > 0.0  # some balls are not touched by a grid point: the margin is needed


@pytest.mark.parametrize("shape", SHAPES, ids=lambda o: o.type)
def test_each_grid_point_s_normal_is_a_supporting_plane_of_its_obstacle(shape):
    """The mesh layer's premise: the whole (convex) primitive lies on the inner side of the
    plane through each grid point with its normal, and the normal is a unit vector."""
    from cdmp.geometry.sampling3d import surface_grid_normals

    g = np.random.default_rng(1)
    pts, nrm = surface_grid_normals([shape], 0.03)
    np.testing.assert_array_equal(pts, surface_grid([shape], 0.03))
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-12)
    x = _on_surface(shape, 4000, g)
    side = np.einsum("ij,kj->ik", nrm, x) - np.einsum("ij,ij->i", nrm, pts)[:, None]
    assert side.max() <= 1e-9
    # and it points outward: a step along it leaves the primitive
    out = sdf_np(Scene3D.from_obstacles([shape]), pts + 1e-3 * nrm)
    assert (out > 0).all()


@pytest.mark.parametrize("shape", SHAPES, ids=lambda o: o.type)
def test_every_surface_point_lies_in_a_grid_point_s_patch(shape):
    """What :class:`SurfacePatches` promises the mesh layer: a face's cells tile it (each
    surface point of a flat face lies in a cell's rectangle, its normal the face's), every
    other surface point lies within rho of a plain or wedge point; a wedge's two normals are
    orthogonal and each supports the primitive, a cell's edges are orthonormal to its normal."""
    from cdmp.geometry.sampling3d import CELL, COVERED, PLAIN, WEDGE, surface_grid_patches

    g = np.random.default_rng(2)
    s = 0.03
    pts, pat = surface_grid_patches([shape], s)
    assert len(pat) == len(pts) and set(np.unique(pat.kind)) <= {PLAIN, CELL, WEDGE, COVERED}
    cell = pat.kind == CELL
    ax = pat.axes[cell]
    np.testing.assert_allclose(np.einsum("ikj,ij->ik", ax, pat.normal[cell]), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("ij,ij->i", ax[:, 0], ax[:, 1]), 0.0, atol=1e-12)
    wedge = pat.kind == WEDGE
    np.testing.assert_allclose(np.einsum("ij,ij->i", pat.axes[wedge, 0], pat.axes[wedge, 1]),
                               0.0, atol=1e-12)  # fmt: skip
    x = _on_surface(shape, 4000, g)
    for k in range(2):  # the wedges' faces support the primitive
        n = pat.axes[wedge, k]
        assert (np.einsum("ij,kj->ik", n, x) - np.einsum("ij,ij->i", n, pts[wedge])[:, None]
                ).max(initial=0.0) <= 1e-9  # fmt: skip
    y = x[:, None, :] - pts[cell][None]
    h = np.abs(np.einsum("kij,ij->ki", y, pat.normal[cell]))
    a = np.abs(np.einsum("kij,ij->ki", y, ax[:, 0]))
    b = np.abs(np.einsum("kij,ij->ki", y, ax[:, 1]))
    in_cell = ((h <= 1e-9) & (a <= pat.half[cell, 0] + 1e-9)
               & (b <= pat.half[cell, 1] + 1e-9)).any(axis=1)  # fmt: skip
    rest = (pat.kind == PLAIN) | wedge
    near = (cKDTree(pts[rest]).query(x)[0] <= s / np.sqrt(2) + 1e-9 if rest.any()
            else np.zeros(len(x), bool))  # fmt: skip
    assert (in_cell | near).all(), shape.type
    if shape.type == "cuboid":  # its faces' cells alone cover it
        assert in_cell.all() and not rest.any() and (pat.kind == COVERED).any()


def test_the_cuboid_kernel_makes_the_reference_grid():
    """A cuboid's grid from the kernel (``_cuboid_grid_nb``) equals the numpy reference's
    (``_surface_grid_np``), point by point in the same order, with the same patches, on
    random sizes, rotations and spacings, thin boxes and a spacing wider than a side
    included."""
    from cdmp.geometry.sampling3d import _surface_grid, _surface_grid_np
    from cdmp.geometry.shapes3d import quat_to_matrix

    g = np.random.default_rng(8)
    for _ in range(30):
        size = g.uniform(0.005, 1.2, 3)
        q = g.normal(size=4)
        box = Cuboid(tuple(g.uniform(-1, 1, 3)), tuple(size), tuple(q / np.linalg.norm(q)))
        spacing = g.choice([0.01, 0.02, 0.05, 0.3])
        pts, pat = _surface_grid(box, spacing)
        ref, rpat = _surface_grid_np(box, spacing, quat_to_matrix(box.quaternion))
        assert pts.shape == ref.shape and len(pat) == len(rpat)
        np.testing.assert_allclose(pts, ref, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(pat.kind, rpat.kind)
        for k in ("normal", "axes", "half"):
            np.testing.assert_allclose(getattr(pat, k), getattr(rpat, k), rtol=0, atol=1e-12)


def test_a_scenes_grid_is_its_obstacles_grids_in_order():
    """``surface_grid_patches`` writes the cuboids' grids straight into the scene's arrays
    and copies the other shapes' in: the same points and patches, in the same order, as each
    obstacle's own grid (:func:`_surface_grid`) one after the other, on a scene of cuboids,
    cylinders and spheres mixed."""
    from cdmp.geometry.sampling3d import _surface_grid, surface_grid_patches

    g = np.random.default_rng(9)
    obs = []
    for k in range(12):
        c = tuple(g.uniform(-1, 1, 3))
        q = g.normal(size=4)
        q = tuple(q / np.linalg.norm(q))
        obs.append([Cuboid(c, tuple(g.uniform(0.02, 0.6, 3)), q),
                    Cylinder(c, float(g.uniform(0.02, 0.2)), float(g.uniform(0.05, 0.5)), q),
                    Sphere(c, float(g.uniform(0.02, 0.2)))][k % 3 if k % 4 else 0])  # fmt: skip
    pts, pat = surface_grid_patches(obs, 0.03)
    parts = [_surface_grid(o, 0.03) for o in obs]
    np.testing.assert_array_equal(pts, np.concatenate([p for p, _ in parts]))
    for key in ("normal", "kind", "axes", "half"):
        want = np.concatenate([getattr(q, key) for _, q in parts])
        np.testing.assert_array_equal(getattr(pat, key), want)
    assert {type(o) for o in obs} == {Cuboid, Cylinder, Sphere}
