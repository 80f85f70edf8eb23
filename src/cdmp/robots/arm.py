"""Any serial arm from its robot description: ``robot: "arm"`` with ``robot_params.urdf``
(and optionally ``srdf`` and ``spheres``) in a problem file, or ``--robot-urdf FILE
[--robot-srdf FILE] [--robot-spheres FILE]`` on the command line.

An arm runs on the Panda's machinery (:mod:`cdmp.robots.panda`: the numba sphere kernels,
the exact FCL layer for what the spheres flag, certified motions, the OMPL planners) over its
own chain, spheres and self pairs (:mod:`cdmp.robots.description`: a spherized URDF's
spheres, or spheres fitted to the URDF's collision geometry; without an SRDF, the self pairs
MoveIt's setup assistant would leave checked; made once and cached).

The learned planners are trained for one robot model (the checkpoint records it) and refuse
an arm they were not trained on; the OMPL planners (``rrt-connect``, ``prm``, ...) plan for
any arm.
"""

from __future__ import annotations

import numpy as np

from cdmp.io import InputError
from cdmp.robots.description import ArmFiles
from cdmp.robots.panda.robot import MOTION_RESOLUTION, Panda

# what an arm's timing assumes where the URDF says nothing (rad/s^2, rad/s^3; or m for a
# prismatic joint): the Panda's smallest of each (Franka's specification)
DEFAULT_ACCELERATION = 7.5
DEFAULT_JERK = 3750.0

__all__ = ["Arm", "ArmFiles"]


class Arm(Panda):
    """A serial arm of a URDF behind the ``Robot`` protocol: its joints within the URDF's
    limits, spheres first and the exact meshes (FCL) for what they flag."""

    name = "arm"

    def __init__(self, files: ArmFiles, goal_tolerance: float = 0.01,
                 resolution: float = MOTION_RESOLUTION):  # fmt: skip
        self.files = files
        super().__init__(goal_tolerance, resolution, description=files,
                         spheres="urdf" if files.spheres else "fitted", exact=True)  # fmt: skip
        self.dof = self.model.dof

    @property
    def model_id(self) -> str:
        d = self.model.description
        return f"arm:{d.name}/{self.model.sphere_kind}+exact:{self.model.fingerprint()}"

    @property
    def timing_limits(self):
        """The URDF's velocity limits; acceleration and jerk, which a URDF does not give,
        :data:`DEFAULT_ACCELERATION` and :data:`DEFAULT_JERK`."""
        from cdmp.robots.timing import TimingLimits

        v = self.model.description.velocity
        if not np.all(np.isfinite(v)):
            raise InputError(self.files.urdf, "a joint without a velocity limit cannot be timed",
                             field="joint.limit.velocity")  # fmt: skip
        n = self.dof
        why = "the URDF's velocity limits, default acceleration and jerk"
        return TimingLimits(v, np.full(n, DEFAULT_ACCELERATION), np.full(n, DEFAULT_JERK), why)
