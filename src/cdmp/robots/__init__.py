"""Robots behind one protocol; ``make_robot`` builds the one a problem set names."""

from __future__ import annotations

from typing import Any

import numpy as np

from cdmp.robots.base import Robot, SceneChecker, path_valid
from cdmp.robots.disk2d import Disk2D

ROBOTS = ("disk2d", "panda")


def make_robot(
    name: str, params: dict[str, Any] | None = None, bounds: np.ndarray | None = None
) -> Robot:
    """The robot of a problem set (``robot``, ``robot_params``, ``bounds`` of SPEC.md)."""
    params = params or {}
    if name == "disk2d":
        return Disk2D(radius=float(params.get("radius", 0.03)), bounds=bounds)
    if name == "panda":
        from cdmp.robots.panda.kinematics import DEFAULT_DESCRIPTION
        from cdmp.robots.panda.robot import Panda  # numba kernels compile on first use

        return Panda(
            description=params.get("description", DEFAULT_DESCRIPTION),
            spheres=params.get("spheres", "fitted"),
        )
    raise ValueError(f"unknown robot {name!r}; known: {', '.join(ROBOTS)}")


__all__ = ["ROBOTS", "Disk2D", "Robot", "SceneChecker", "make_robot", "path_valid"]
