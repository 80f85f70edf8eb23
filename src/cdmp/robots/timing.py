"""Executable trajectories: a plan's waypoints given times, velocities and accelerations under
the robot's joint limits, with toppra (time-optimal path parameterisation).

The path is a cubic spline through the waypoints (in the waypoints' own path-length
parameter); toppra finds the fastest timing along it under the velocity and acceleration
limits, and ``ParametrizeSpline`` makes it a cubic spline in time, so its jerk is finite. The
result is then sampled on a fine grid and, where a limit is exceeded there (toppra's
discretisation, or a jerk limit it does not know), slowed uniformly: stretching time by ``k``
divides velocity by ``k``, acceleration by ``k**2`` and jerk by ``k**3``. So every limit holds
at every sample written, and the sampled jerk is what a controller would see.

A spline through the waypoints is not the polyline between them, and the polyline is what the
planner checked. With a checker, the timed trajectory is checked too (every sample written
and every motion between two); where it is not free, the waypoints are densified along the
polyline (the spline then hugs it) and the timing is done again, up to
``TimingConfig.densify_rounds`` times. Whether it ended free is written beside it
(``collision_free``). When no spline stays clear (a plan that grazes an obstacle), the plan's
own straight motions are timed from rest to rest, each with a quintic time scaling
(:func:`stop_at_waypoints`): exactly the motions the planner checked, slower.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib.metadata import version

import numpy as np

from cdmp.types import TimedTrajectory


@dataclass(frozen=True)
class TimingLimits:
    """Per-joint limits, ``(D,)`` each: velocity (units/s), acceleration (units/s²), jerk
    (units/s³, or None: not limited). ``source`` says where they come from."""

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray | None = None
    source: str = ""

    def __post_init__(self):
        for name in ("velocity", "acceleration", "jerk"):
            v = getattr(self, name)
            if v is None:
                continue
            v = np.asarray(v, dtype=np.float64)
            if v.ndim != 1 or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise ValueError(f"{name} limits must be finite and > 0, got {v}")
            object.__setattr__(self, name, v)

    def scaled(self, s: float) -> TimingLimits:
        """The limits of the same motion slowed to speed fraction ``s`` (0 < s <= 1):
        velocity × s, acceleration × s², jerk × s³."""
        if not 0 < s <= 1:
            raise ValueError(f"speed scale must be in (0, 1], got {s}")
        j = None if self.jerk is None else self.jerk * s**3
        return TimingLimits(self.velocity * s, self.acceleration * s**2, j, self.source)

    def to_dict(self) -> dict:
        return {
            "velocity": self.velocity.tolist(),
            "acceleration": self.acceleration.tolist(),
            "jerk": None if self.jerk is None else self.jerk.tolist(),
            "source": self.source,
        }


@dataclass(frozen=True)
class TimingConfig:
    """``dt``: the sampling period written (s); ``check_dt``: the finer period on which the
    limits are verified; ``densify_rounds``: how often the waypoints are doubled when the
    timed path is not free; ``slack``: relative excess tolerated before slowing down."""

    dt: float = 0.01
    check_dt: float = 0.001
    densify_rounds: int = 4
    slack: float = 1e-6

    def __post_init__(self):
        if not (self.dt > 0 and self.check_dt > 0):
            raise ValueError("dt and check_dt must be > 0")
        if self.densify_rounds < 0:
            raise ValueError("densify_rounds must be >= 0")


def _dedupe(path: np.ndarray) -> np.ndarray:
    """Consecutive repeated waypoints dropped (a spline needs a strictly increasing
    parameter)."""
    keep = np.r_[True, np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-12]
    return path[keep]


def densify(path: np.ndarray, factor: int) -> np.ndarray:
    """``path (H, D)`` with ``factor - 1`` evenly spaced states inserted on each segment ->
    ``((H - 1) * factor + 1, D)``."""
    if factor <= 1 or len(path) < 2:
        return path
    u = np.arange(factor) / factor
    seg = path[:-1, None, :] + (path[1:] - path[:-1])[:, None, :] * u[None, :, None]
    return np.concatenate([seg.reshape(-1, path.shape[1]), path[-1:]])


def _toppra(path: np.ndarray, limits: TimingLimits):
    """The time-optimal spline-in-time trajectory along a spline through ``path``."""
    import logging

    import toppra
    import toppra.algorithm as algo
    import toppra.constraint as con

    logging.getLogger("toppra").setLevel(logging.WARNING)
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))]
    geometric = toppra.SplineInterpolator(s / s[-1], path)
    constraints = [
        con.JointVelocityConstraint(limits.velocity),
        con.JointAccelerationConstraint(limits.acceleration),
    ]
    inst = algo.TOPPRA(constraints, geometric, parametrizer="ParametrizeSpline")
    traj = inst.compute_trajectory(0.0, 0.0)
    if traj is None:
        raise RuntimeError("toppra found no feasible timing along the path")
    return traj


def _excess(t: np.ndarray, limits: TimingLimits, traj) -> float:
    """The uniform time stretch ``k >= 1`` that brings the sampled velocity, acceleration and
    (finite-difference) jerk within the limits."""
    qd, qdd = traj(t, 1), traj(t, 2)
    k = max(1.0, float(np.max(np.abs(qd) / limits.velocity)))
    k = max(k, float(np.sqrt(np.max(np.abs(qdd) / limits.acceleration))))
    if limits.jerk is not None and len(t) > 1:
        jerk = np.diff(qdd, axis=0) / np.diff(t)[:, None]
        k = max(k, float(np.cbrt(np.max(np.abs(jerk) / limits.jerk))))
    return k


def time_parameterize(
    path: np.ndarray,
    limits: TimingLimits,
    cfg: TimingConfig = TimingConfig(),
    checker=None,
) -> TimedTrajectory:
    """Times for the plan ``path (H, D)`` -> a :class:`TimedTrajectory` sampled every
    ``cfg.dt`` (the last sample at the end, exactly the goal), at rest at both ends.

    ``checker``: a :class:`~cdmp.robots.base.SceneChecker`; when given, the timed samples and
    the motions between them are checked, the waypoints densified while they collide, and
    ``collision_free`` set.
    """
    path = np.asarray(path, dtype=np.float64)
    if path.ndim != 2 or len(path) == 0:
        raise ValueError(f"a path is (H, D), got shape {path.shape}")
    if len(limits.velocity) != path.shape[1]:
        raise ValueError(f"limits for {len(limits.velocity)} joints, path has {path.shape[1]}")
    lib = f"toppra {version('toppra')}"
    base = _dedupe(path)
    if len(base) < 2:  # nothing to move: one sample at rest
        q = path[:1]
        z = np.zeros_like(q)
        free = None if checker is None else bool(checker.states_valid(q).all())
        return TimedTrajectory(np.zeros(1), q, z, z, limits.to_dict(), free, lib, 0, 1.0)
    for r in range(cfg.densify_rounds + 1):
        try:
            traj = _toppra(densify(base, 2**r), limits)
        except RuntimeError:  # toppra found no timing: time the waypoints themselves
            break
        m = max(2, int(np.ceil(traj.duration / cfg.check_dt)) + 1)
        fine = np.linspace(0.0, traj.duration, m)
        k = _excess(fine, limits, traj) * (1 + cfg.slack)
        n = max(2, int(np.ceil(traj.duration * k / cfg.dt)) + 1)
        t = np.linspace(0.0, traj.duration * k, n)
        tau = t / k
        q = traj(tau)
        q[0], q[-1] = path[0], path[-1]
        qd, qdd = traj(tau, 1) / k, traj(tau, 2) / k**2
        qd[0] = qd[-1] = 0.0
        free = None
        if checker is not None:  # the samples written, and the motions between them
            free = bool(checker.states_valid(q).all()) and bool(
                checker.motions_valid(q[:-1], q[1:]).all()
            )
            if not free:
                continue
        return TimedTrajectory(t, q, qd, qdd, limits.to_dict(), free, lib, r, k)
    # no spline kept clear (a plan that grazes an obstacle), or toppra found no timing:
    # follow the checked motions themselves, at rest at every waypoint
    t, q, qd, qdd = stop_at_waypoints(base, limits, cfg.dt)
    q[0], q[-1] = path[0], path[-1]
    free = None
    if checker is not None:
        free = bool(checker.states_valid(q).all())
        free = free and bool(checker.motions_valid(q[:-1], q[1:]).all())
    return TimedTrajectory(t, q, qd, qdd, limits.to_dict(), free, "quintic rest-to-rest", r,
                           1.0, "waypoints")  # fmt: skip


# the quintic rest-to-rest time scaling s(u) = 10u³ - 15u⁴ + 6u⁵ on u in [0, 1]: its peak
# velocity, acceleration and jerk per unit of motion, times T, T², T³
_PEAK_V, _PEAK_A, _PEAK_J = 1.875, 10 / np.sqrt(3), 60.0


def _quintic(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (10 * u**3 - 15 * u**4 + 6 * u**5, 30 * u**2 - 60 * u**3 + 30 * u**4,
            60 * u - 180 * u**2 + 120 * u**3)  # fmt: skip


def stop_at_waypoints(
    path: np.ndarray, limits: TimingLimits, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each straight motion of ``path (H, D)`` (no repeated states) timed from rest to rest
    with a quintic time scaling, as short as the limits allow: the motions exactly as the
    planner checked them, slower than a spline. Sampled every ``dt`` and at every waypoint
    -> ``(t (T,), q, qd, qdd (T, D))``."""
    ts, qs, vs, accs = [np.zeros(1)], [path[:1]], [np.zeros((1, path.shape[1]))], []
    accs.append(np.zeros((1, path.shape[1])))
    t0 = 0.0
    for a, b in zip(path[:-1], path[1:]):
        d = b - a
        T = max(
            _PEAK_V * float(np.max(np.abs(d) / limits.velocity)),
            float(np.sqrt(_PEAK_A * np.max(np.abs(d) / limits.acceleration))),
            0.0
            if limits.jerk is None
            else float(np.cbrt(_PEAK_J * np.max(np.abs(d) / limits.jerk))),
        )
        n = max(1, int(np.ceil(T / dt)))
        u = np.arange(1, n + 1) / n  # ends exactly at the waypoint
        sv, sd, sdd = _quintic(u)
        ts.append(t0 + u * T)
        qs.append(a + sv[:, None] * d)
        vs.append(sd[:, None] * d / T)
        accs.append(sdd[:, None] * d / T**2)
        t0 += T
    return np.concatenate(ts), np.concatenate(qs), np.concatenate(vs), np.concatenate(accs)


__all__ = ["TimingConfig", "TimingLimits", "densify", "stop_at_waypoints", "time_parameterize"]
