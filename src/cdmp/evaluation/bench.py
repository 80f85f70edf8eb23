"""The benchmark runner: every planner on the same problems, scored alike (``cdmp.results/v1``)."""

from __future__ import annotations

import platform
import time
import traceback
from collections.abc import Sequence
from dataclasses import asdict

import numpy as np

from cdmp.evaluation.metrics import score_trajectory
from cdmp.io import invalid_endpoints
from cdmp.planning import Planner
from cdmp.robots import make_robot
from cdmp.types import PlanRecord, PlanResult, ProblemSet


def machine_description() -> str:
    import os

    return f"{platform.node()} {platform.machine()} {os.cpu_count()} cpus, {platform.system()}"


def run_planner(
    planner: Planner,
    ps: ProblemSet,
    seed: int = 0,
    timeout: float | None = None,
    skip: dict[str, str] | None = None,
    progress=None,
    robot=None,
    offset: int = 0,
) -> tuple[list[dict], list[tuple[str, PlanResult]]]:
    """Plan and score every problem. A planner that raises, or overruns ``timeout`` seconds,
    fails that problem; it never stops the run. ``offset``: the index of the first problem
    in the whole set (a part of a set planned elsewhere draws the same streams).

    Returns ``(per_problem rows, [(id, PlanResult)])``.
    """
    robot = robot or make_robot(ps.robot, ps.robot_params, ps.bounds)
    skip = skip or {}
    if hasattr(planner, "prepare"):  # a learned planner loads and checks its checkpoint once
        planner.prepare(robot)
    rows, plans = [], []
    for k, p in enumerate(ps.problems):
        if p.id in skip:
            rows.append({"id": p.id, "valid": False, "reason": skip[p.id]})
            plans.append((p.id, PlanResult(None, 0.0, PlanRecord(error=skip[p.id]))))
            if progress:
                progress()
            continue
        # Each problem gets its own stream, so a planner's result on problem k does not depend
        # on which problems came before it.
        rng = np.random.default_rng(np.random.SeedSequence([seed, offset + k]))
        t0 = time.perf_counter()
        try:
            result = planner.plan(p, robot, rng)
            elapsed = time.perf_counter() - t0
        except Exception as e:  # a planner's crash is its failure, not the benchmark's
            elapsed = time.perf_counter() - t0
            result = PlanResult(
                None,
                record=PlanRecord(
                    error=f"{type(e).__name__}: {e}",
                    detail={"traceback": traceback.format_exc(limit=3)},
                ),
            )
        result.time_s = elapsed
        score = score_trajectory(robot, p, result.trajectory)
        if timeout is not None and elapsed > timeout:
            score.success = False
            score.reason = (score.reason + "; " if score.reason else "") + "timed out"
        row = {"id": p.id, **asdict(score), "time_s": elapsed}
        if result.record.error:
            row["error"] = result.record.error
        row["record"] = {k: v for k, v in result.record.to_dict().items() if k != "detail"}
        rows.append(row)
        plans.append((p.id, result))
        if progress:
            progress()
    return rows, plans


# a plan counts as within its budget up to this share past it: a step that has begun runs to
# its end (SPEC.md), and the clock is read between steps
BUDGET_SLACK = 0.05


def summarize(rows: Sequence[dict], budget_s: float | None = None) -> dict:
    """Rates over valid problems; times over all valid problems; path length over successes.
    With a finite ``budget_s`` (the planners' time limit), also the share of valid problems
    solved within it (:data:`BUDGET_SLACK` past it at most): a plan certified long after
    the budget is a success, but not one made in time."""
    valid = [r for r in rows if r.get("valid", True)]
    n = len(valid)

    def rate(key):  # None (JSON null) when no problem is valid: JSON has no NaN
        return float(np.mean([bool(r[key]) for r in valid])) if n else None

    in_budget = {}
    if budget_s is not None and np.isfinite(budget_s):
        late = budget_s * (1 + BUDGET_SLACK)
        made = [bool(r["success"]) and r["time_s"] <= late for r in valid]
        in_budget = {
            "budget_s": float(budget_s),
            "success_in_budget_rate": float(np.mean(made)) if n else None,
        }

    times = np.array([r["time_s"] for r in valid])
    lengths = [r["path_length"] for r in valid if r["success"] and r["path_length"] is not None]
    stages = stage_times(valid)
    passed = [r for r in valid if passed_check(r)]
    return {
        "n_valid": n,
        "success_rate": rate("success"),
        "collision_free_rate": rate("collision_free"),
        "goal_reached_rate": rate("goal_reached"),
        "median_time_s": float(np.median(times)) if n else None,
        "mean_time_s": float(np.mean(times)) if n else None,
        "p95_time_s": float(np.percentile(times, 95)) if n else None,
        "median_path_length": float(np.median(lengths)) if lengths else None,
        # per stage, over every valid problem (0 where a plan did not need the stage)
        "median_stage_s": {k: float(np.median(v)) for k, v in stages.items()},
        "mean_stage_s": {k: float(np.mean(v)) for k, v in stages.items()},
        # learned planners: plans their own (observation) check passed, and of those the ones
        # the true geometry rejects (the check let a collision through)
        "passed_check": len(passed),
        "passed_check_collides": sum(not r["collision_free"] for r in passed),
        **in_budget,
    }


def passed_check(row: dict) -> bool:
    """Whether a result row's planner believed its plan free: its observation check passed
    the plan it returned (after repair, or the classical fallback's plan)."""
    rec = row.get("record") or {}
    return rec.get("violations_after") == 0 or rec.get("fallback") in ("segments", "whole")


def stage_times(rows: Sequence[dict]) -> dict[str, np.ndarray]:
    """``{stage: seconds (n,)}`` over ``rows`` (0 where a plan did not run the stage), in the
    order the stages ran (that of the plan that ran the most of them)."""
    recs = [(r.get("record") or {}).get("stages") or {} for r in rows]
    names = list(max(recs, key=len, default={}))
    names += [k for rec in recs for k in rec if k not in names]
    return {k: np.array([rec.get(k, 0.0) for rec in recs]) for k in dict.fromkeys(names)}


def _results_header(ps: ProblemSet, n_invalid: int, problems_file, seed: int, machine: str):
    """A ``cdmp.results/v1`` dict before any planner's entry."""
    return {
        "format": "cdmp.results/v1",
        "problems_file": problems_file,
        "robot": ps.robot,
        "n_problems": len(ps),
        "n_invalid": n_invalid,
        "machine": machine,
        "seed": seed,
        "planners": {},
    }


def _prepare(planners: dict, robot) -> None:
    """Each learned planner loads and checks its checkpoint for ``robot``, once."""
    for planner in planners.values():
        if hasattr(planner, "prepare"):
            planner.prepare(robot)


def bench(
    ps: ProblemSet,
    planners: dict[str, Planner],
    problems_file: str | None = None,
    seed: int = 0,
    timeout: float | None = None,
    progress_factory=None,
    budget_s: float | None = None,
) -> tuple[dict, dict[str, list[tuple[str, PlanResult]]]]:
    """Run each planner on every problem -> ``(cdmp.results/v1 dict, {planner: plans})``.
    ``budget_s``: the planners' time limit, for :func:`summarize`'s success within it."""
    robot = make_robot(ps.robot, ps.robot_params, ps.bounds)
    skip = invalid_endpoints(ps, robot)
    results = _results_header(ps, len(skip), problems_file, seed, machine_description())
    all_plans = {}
    _prepare(planners, robot)  # every checkpoint loaded and checked before any runs
    for name, planner in planners.items():
        progress = progress_factory(name, len(ps)) if progress_factory else None
        rows, plans = run_planner(planner, ps, seed, timeout, skip, progress, robot)
        results["planners"][name] = {**summarize(rows, budget_s), "per_problem": rows}
        all_plans[name] = plans
    return results, all_plans


def _bench_part(ps: ProblemSet, names: list[str], options, seed: int, timeout, offset: int):
    """A Ray task: every planner on a part of a problem set -> ``{name: (rows, plans)}``."""
    from cdmp.experts.ompl_planner import seed_ompl
    from cdmp.planners import make_planner

    seed_ompl(seed + offset)  # this worker's OMPL stream
    robot = make_robot(ps.robot, ps.robot_params, ps.bounds)
    skip = invalid_endpoints(ps, robot)
    out = {}
    for name in names:
        planner = make_planner(name, options)
        out[name] = run_planner(planner, ps, seed, timeout, skip, None, robot, offset)
    return out


def bench_ray(
    ps: ProblemSet,
    names: list[str],
    options,
    address: str = "local",
    workers: int | None = None,
    problems_file: str | None = None,
    seed: int = 0,
    timeout: float | None = None,
    parts: int | None = None,
    budget_s: float | None = None,
) -> tuple[dict, dict[str, list[tuple[str, PlanResult]]]]:
    """:func:`bench` with the problems split over Ray workers (a cluster's ``address`` or a
    local one of ``workers`` CPUs), merged into one ``cdmp.results/v1`` in the set's order.
    Problem ``k`` draws the stream it draws in a local run; a classical planner's OMPL
    stream is its worker's own."""
    import dataclasses

    from cdmp.cluster import connect_ray

    ray = connect_ray(address, workers)
    from cdmp.planners import make_planner

    robot = make_robot(ps.robot, ps.robot_params, ps.bounds)
    # refuse a checkpoint of another robot here, before any task runs
    _prepare({n: make_planner(n, options) for n in names}, robot)
    n = parts or max(1, int(ray.cluster_resources().get("CPU", 1)))
    bounds = np.linspace(0, len(ps), n + 1).astype(int)
    task = ray.remote(num_cpus=1, max_calls=1)(_bench_part)
    refs = [
        task.remote(
            dataclasses.replace(ps, problems=ps.problems[a:b]),
            names,
            options,
            seed,
            timeout,
            int(a),
        )  # fmt: skip
        for a, b in zip(bounds[:-1], bounds[1:])
        if b > a
    ]
    outs = ray.get(refs)
    results = _results_header(ps, len(invalid_endpoints(ps, robot)), problems_file, seed,
                              f"ray ({len(refs)} parts): " + machine_description())  # fmt: skip
    all_plans = {}
    for name in names:
        rows = [r for o in outs for r in o[name][0]]
        plans = [pl for o in outs for pl in o[name][1]]
        results["planners"][name] = {**summarize(rows, budget_s), "per_problem": rows}
        all_plans[name] = plans
    return results, all_plans


def results_table(results: dict, title: str | None = None):
    """A rich Table of one results dict."""
    from rich.table import Table

    t = Table(
        title=title
        or f"{results.get('n_problems')} problems ({results.get('n_invalid', 0)} invalid, left out)"
    )
    errors = {
        n: sum(
            1
            for r in v["per_problem"]
            if r.get("error") and r.get("valid", True) and "Error" in str(r.get("error"))
        )
        for n, v in results["planners"].items()
    }
    cols = ["planner", "success", "coll-free", "goal", "t median", "t p95", "length"]
    budgeted = any(r.get("success_in_budget_rate") is not None
                   for r in results["planners"].values())  # fmt: skip
    if budgeted:
        cols.insert(2, "in budget")
    lied = any(r.get("passed_check") for r in results["planners"].values())
    if lied:
        cols.append("check passed, collides")
    if any(errors.values()):
        cols.append("crashed")
    for col in cols:
        t.add_column(col, justify="right" if col != "planner" else "left")
    for name, r in results["planners"].items():
        ml = r.get("median_path_length")
        t.add_row(
            name,
            _pct(r["success_rate"]),
            *([_pct(r.get("success_in_budget_rate"))] if budgeted else []),
            _pct(r["collision_free_rate"]),
            _pct(r["goal_reached_rate"]),
            _fmt_time(r["median_time_s"]),
            _fmt_time(r["p95_time_s"]),
            "-" if ml is None else f"{ml:.3f}",
            *([_lied(r)] if lied else []),
            *([str(errors[name])] if any(errors.values()) else []),
        )
    return t


def _lied(summary: dict) -> str:
    """``"k of n"``: of the plans a planner's check passed, those that collide."""
    n = summary.get("passed_check")
    return f"{summary.get('passed_check_collides', 0)} of {n}" if n else "-"


def stages_table(results: dict, title: str | None = None):
    """A rich Table: the median / mean milliseconds of each stage, per planner that reports
    more than one stage (the learned ones) -> Table or None."""
    from rich.table import Table

    per = {
        n: (v.get("median_stage_s") or {}, v.get("mean_stage_s") or {})
        for n, v in results["planners"].items()
        if len(v.get("median_stage_s") or {}) > 1
    }
    if not per:
        return None
    names: list[str] = []
    for med, _ in per.values():
        names += [k for k in med if k not in names]
    # a row per stage, a column per planner: narrow terminals keep it readable
    t = Table(title=title or "time per stage, ms: median / mean over the problems")
    t.add_column("stage")
    for n in per:
        t.add_column(n, justify="right")
    for k in names:
        t.add_row(
            k,
            *(
                "-" if k not in med else f"{1000 * med[k]:.1f} / {1000 * mean[k]:.1f}"
                for med, mean in per.values()
            ),
        )
    return t


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"


def _fmt_time(s: float | None) -> str:
    if s is None or not np.isfinite(s):
        return "-"
    return f"{1000 * s:.1f} ms" if s < 1 else f"{s:.2f} s"
