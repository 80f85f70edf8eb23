"""Robots behind one protocol; ``make_robot`` builds the one a problem set names."""

from __future__ import annotations

from typing import Any

import numpy as np

from cdmp.robots.base import Robot, SceneChecker, path_valid
from cdmp.robots.disk2d import Disk2D

ROBOTS = ("disk2d", "panda", "arm")


def make_robot(
    name: str, params: dict[str, Any] | None = None, bounds: np.ndarray | None = None
) -> Robot:
    """The robot of a problem set (``robot``, ``robot_params``, ``bounds`` of SPEC.md)."""
    params = params or {}
    if name == "disk2d":
        return Disk2D(
            radius=float(params.get("radius", 0.03)),
            bounds=bounds,
            max_speed=float(params.get("max_speed", 1.0)),
            max_acceleration=float(params.get("max_acceleration", 2.0)),
        )
    if name == "panda":
        from cdmp.robots.panda.kinematics import DEFAULT_DESCRIPTION
        from cdmp.robots.panda.robot import Panda  # numba kernels compile on first use

        return Panda(
            description=params.get("description", DEFAULT_DESCRIPTION),
            spheres=params.get("spheres", "fitted"),
        )
    if name == "arm":
        from cdmp.robots.arm import Arm, ArmFiles

        return Arm(ArmFiles.from_params(params, prefix="robot_params."))
    raise ValueError(f"unknown robot {name!r}; known: {', '.join(ROBOTS)}")


def legacy_model_id() -> str:
    """What a Panda dataset or checkpoint that records no robot model was made with."""
    from cdmp.robots.panda.robot import Panda

    return Panda(description="legacy").model_id


def check_model(recorded: str | None, robot: Robot, source, what: str) -> None:
    """Refuse ``what`` (a dataset, a checkpoint) at ``source`` made with another collision
    model than ``robot``'s; ``recorded`` None means the legacy Panda (made before models were
    recorded). Robots without a ``model_id`` (disk2d) have nothing to compare."""
    current = getattr(robot, "model_id", None)
    if current is None:
        return
    recorded = recorded or legacy_model_id()
    if recorded != current:
        from cdmp.io import InputError

        raise InputError(
            source,
            f"this {what} was made with robot model {recorded!r}, the problems use "
            f"{current!r}; make one with this model (`cdmp generate`, `cdmp train`) or plan "
            f"for the model it was made with (robot_params.description)",
            field="robot_model",
        )


__all__ = [
    "ROBOTS",
    "Disk2D",
    "Robot",
    "SceneChecker",
    "check_model",
    "legacy_model_id",
    "make_robot",
    "path_valid",
]
