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
