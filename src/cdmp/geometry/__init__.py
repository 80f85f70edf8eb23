"""Primitives, signed distances (numpy, numba, torch), point sampling and rendering."""

from cdmp.geometry.sampling import render_occupancy, sample_surface_points
from cdmp.geometry.shapes2d import Scene2D, sdf, sdf_np

__all__ = ["Scene2D", "render_occupancy", "sample_surface_points", "sdf", "sdf_np"]
