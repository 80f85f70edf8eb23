"""cdmp: neural motion planning with cascaded diffusion models.

``import cdmp`` stays light: the Python API (:mod:`cdmp.api`) and the obstacle types load on
first use. ``cdmp.load_planner("cascade")`` returns a planner to call ``plan`` on.
"""

__version__ = "0.1.0"

_LAZY = {
    "load_planner": "cdmp.api",
    "Plan": "cdmp.api",
    "PlannerHandle": "cdmp.api",
    "Box2D": "cdmp.types",
    "Circle": "cdmp.types",
    "Cuboid": "cdmp.types",
    "Cylinder": "cdmp.types",
    "Sphere": "cdmp.types",
    "Problem": "cdmp.types",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'cdmp' has no attribute {name!r}")


__all__ = ["__version__", *_LAZY]
