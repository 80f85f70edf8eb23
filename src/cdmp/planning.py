"""What every planner answers to, and what the command line can tell one: the planner
protocol, :class:`PlannerOptions` and where a learned planner finds its checkpoint.

This module imports no planner: planners import it, and only the registry
(:mod:`cdmp.planners`) imports the planners."""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from cdmp.io import InputError
from cdmp.robots.base import Robot
from cdmp.types import PlanResult, Problem


class Deadline:
    """A planner's time budget (``PlannerOptions.time_limit`` seconds from its start):
    ``left()`` seconds remain, ``passed()`` once none do. ``math.inf``: no budget."""

    def __init__(self, seconds: float):
        self.limit = float(seconds)
        self.end = time.perf_counter() + self.limit

    def left(self) -> float:
        return self.end - time.perf_counter()

    def passed(self) -> bool:
        return self.left() <= 0


@runtime_checkable
class Planner(Protocol):
    name: str

    def plan(self, problem: Problem, robot: Robot, rng: np.random.Generator) -> PlanResult:
        """Plan one problem. ``PlanResult.trajectory`` is ``(H, D)`` or ``None``; its
        ``record`` says how (counts, stage times, fallback). A planner may also have
        ``prepare(robot)``, called once before its problems: it loads what it needs and
        raises :class:`~cdmp.io.InputError` when that cannot serve ``robot``."""
        ...


@dataclass(frozen=True)
class PlannerOptions:
    """What the command line can say to any planner; each planner takes what it needs.

    ``sampling``: overrides of a learned planner's sampling settings (field name -> value,
    only those the user gave), applied once, over the checkpoint's own, with
    ``dataclasses.replace``; a planner leaves out the fields it does not have.
    """

    # seconds: a classical planner's budget; a learned planner's for the whole plan (more
    # draws, repair, re-planning and fallback stop when it is spent; math.inf: no budget)
    time_limit: float = 1.0
    checkpoint: str | None = None  # learned planners: a run folder; None = bundled
    device: str | None = None  # None: picked automatically
    sampling: Mapping[str, Any] = field(default_factory=dict)
    collision_check: str = "observed"  # or "truth": repair against the true obstacles
    guidance: str | None = None  # cascade top level: None, "gt" or "noisy"

    def __post_init__(self):
        if not self.time_limit > 0:
            raise ValueError(f"time limit must be > 0 seconds, got {self.time_limit}")
        if self.collision_check not in ("observed", "truth"):
            raise ValueError(
                f"collision check must be 'observed' or 'truth', got {self.collision_check!r}"
            )
        object.__setattr__(
            self, "sampling", {k: v for k, v in dict(self.sampling).items() if v is not None}
        )

    def checkpoint_for(self, *names: str) -> str | None:
        """``--checkpoint RUN`` (one learned planner) or ``--checkpoint a=RUN1,b=RUN2``;
        the first of ``names`` found wins."""
        if not self.checkpoint:
            return None
        if "=" not in self.checkpoint:
            return self.checkpoint
        pairs = dict(p.split("=", 1) for p in self.checkpoint.split(",") if "=" in p)
        for n in names:
            if n in pairs:
                return pairs[n]
        return None


def bundled_checkpoint(robot: str, method: str = "cascade") -> str:
    """The checkpoint shipped in the package for ``robot`` and ``method``."""
    path = resources.files("cdmp") / "assets" / "checkpoints" / f"{robot}-{method}"
    if not path.is_dir():
        raise InputError(
            None,
            f"no bundled {method} checkpoint for robot {robot!r}; pass "
            f"--checkpoint RUN (see `cdmp train --method {method}`)",
            field="--checkpoint",
        )
    return str(path)


def bundled_names() -> list[str]:
    """The checkpoints shipped in the package, by name (``disk2d-cascade``, ...)."""
    root = resources.files("cdmp") / "assets" / "checkpoints"
    return sorted(p.name for p in root.iterdir() if p.is_dir())


def resolve_checkpoint(value: str, field: str = "--checkpoint") -> str:
    """A run folder as given, or the bundled checkpoint of that name (``disk2d-cascade-mixed``);
    neither: refused with the names there are."""
    if Path(value).is_dir():
        return value
    if value in bundled_names():
        return str(resources.files("cdmp") / "assets" / "checkpoints" / value)
    raise InputError(value, f"no such checkpoint: a run folder or one of "
                     f"{', '.join(bundled_names())}", field=field)  # fmt: skip


def checkpoint_path(options: PlannerOptions, robot: str, method: str, *names: str) -> str:
    """``--checkpoint`` for this planner (by any of ``names``: a run folder or a bundled
    name), else the bundled one for ``robot`` and ``method``."""
    given = options.checkpoint_for(*names)
    return resolve_checkpoint(given) if given else bundled_checkpoint(robot, method)
