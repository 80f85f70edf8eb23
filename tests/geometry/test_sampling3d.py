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
