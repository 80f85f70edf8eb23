"""The ``cdmp`` command line: thin; parse, call the library, report.

Bad input ends with exit code 2 and one line naming the file, the problem and the field.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from contextlib import contextmanager
from importlib import resources
from pathlib import Path

from cdmp.io import InputError

EXIT_BAD_INPUT = 2


TIME_LIMIT_HELP = (
    "seconds per problem: a classical planner's budget; a learned planner's for the whole "
    "plan (more draws, repair, re-planning, fallback stop when it is spent, and the best "
    "plan so far is returned, its record's out_of_time set; inf: no budget)"
)


def _progress(total: int, desc: str):
    from tqdm import tqdm

    return tqdm(
        total=total,
        desc=desc,
        unit="it",
        dynamic_ncols=True,
        leave=False,
        disable=None if not os.environ.get("CDMP_PROGRESS") else False,
    )


def _bar_factory(bars: list, prefix: str):
    """``factory(planner, n) -> update``: one progress bar per planner (kept in ``bars``)."""

    def factory(name, n):
        bar = _progress(n, f"{prefix} {name}")
        bars.append(bar)
        return bar.update

    return factory


def _bundled(name: str) -> Path:
    return Path(str(resources.files("cdmp") / "assets" / name))


# ---------------------------------------------------------------------------------------------
# commands
# ---------------------------------------------------------------------------------------------


def cmd_problems(a) -> int:
    from cdmp.experts.ompl_planner import ExpertConfig, OMPLExpert, seed_ompl
    from cdmp.io import save_problems
    from cdmp.scenes import make_domain

    domain = make_domain(a.domain, _arm_files(a))
    solvable = None
    if not a.no_verify:
        seed_ompl(a.seed)
        # a work budget, not the clock: the same problems on any machine under any load
        its = a.verify_iterations if a.verify_iterations > 0 else None
        cfg = ExpertConfig(time_limit=a.verify_time, n_states=None, iterations=its)
        expert = OMPLExpert(domain.robot(), cfg)

        def solvable(p):
            return expert.plan(p.obstacles, p.start, p.goal)[0] is not None

    probs = []
    with _progress(a.num, f"problems {a.domain}") as bar:
        for i in range(a.num):
            probs.append(domain.sample(a.seed, i, solvable))
            bar.update()
    save_problems(a.out, domain.problem_set(probs))
    print(f"wrote {a.num} {a.domain} problems to {a.out}")
    return 0


def cmd_generate(a) -> int:
    import time
    from dataclasses import replace

    from cdmp.data.generate import GenerateConfig, generate
    from cdmp.scenes import make_domain

    try:
        expert = make_domain(a.domain).expert_config()
    except KeyError as e:
        raise InputError(None, str(e.args[0]), field="--domain") from None
    try:
        if a.expert:
            expert = replace(expert, planner=a.expert)
        if a.expert_time:  # a clock budget asked for: the shards then depend on the machine
            expert = replace(expert, time_limit=a.expert_time, iterations=None)
        if a.expert_iterations:
            expert = replace(expert, iterations=a.expert_iterations)
        if a.hybrid:
            expert = replace(expert, spline=True)
        if a.certify_each:
            expert = replace(expert, certify_last=False)
    except ValueError as e:
        raise InputError(None, str(e.args[0]), field="--expert") from None
    cfg = GenerateConfig(
        domain=a.domain, num=a.num, seed=a.seed, shard_size=a.shard_size, expert=expert
    )
    t0 = time.perf_counter()
    with _progress(a.num, f"generate {a.domain}") as bar:
        man = generate(cfg, a.out, workers=a.workers, progress=bar.update,
                       overwrite=a.overwrite, ray=a.ray)  # fmt: skip
    dt = time.perf_counter() - t0
    n = sum(s["range"][1] - s["range"][0] for s in man["shards"])
    print(
        f"{a.out}: {n} trajectories in {len(man['shards'])} shards "
        f"({'complete' if man['complete'] else 'incomplete'}); {dt:.1f} s this run"
    )
    return 0


def _arm_files(a):
    """``--robot-urdf``, ``--robot-srdf``, ``--robot-spheres`` -> :class:`ArmFiles` (None
    when no URDF is named)."""
    if not getattr(a, "robot_urdf", None):
        for key in ("robot_srdf", "robot_spheres"):
            if getattr(a, key, None):
                raise InputError(None, "needs --robot-urdf", field="--" + key.replace("_", "-"))
        return None
    from cdmp.robots.description import ArmFiles

    return ArmFiles.from_params(
        {"urdf": a.robot_urdf, "srdf": a.robot_srdf, "spheres": a.robot_spheres},
        Path.cwd(),
        None,
        "--robot-",
    )


def _load_checked(path, strict: bool, a=None):
    from cdmp.io import invalid_endpoints, load_problems
    from cdmp.robots import make_robot

    ps = load_problems(path)
    files = _arm_files(a) if a is not None else None
    if files is not None:  # planned for that arm instead; its joints' number is checked below
        from dataclasses import replace

        ps = replace(ps, robot="arm", robot_params=files.params(), bounds=None)
    robot = make_robot(ps.robot, ps.robot_params, ps.bounds)
    bad = invalid_endpoints(ps, robot, path)
    if bad and strict:
        pid, why = next(iter(bad.items()))
        field, msg = why.split(": ", 1)
        raise InputError(path, msg, problem_id=pid, field=field)
    return ps, robot, bad


def _int_triple(text: str) -> tuple[int, int, int]:
    try:
        a, b, c = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected three integers as A,B,C, got {text!r}"
        ) from None
    if min(a, b, c) < 1 or b > a:
        raise argparse.ArgumentTypeError(f"expected C1 >= C2 >= 1 and K >= 1, got {text!r}")
    return a, b, c


def _int_pair(text: str) -> tuple[int, int]:
    try:
        a, b = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two integers as A,B, got {text!r}") from None
    if a < 1 or b < 0:
        raise argparse.ArgumentTypeError(f"point counts must be positive, got {text!r}")
    return a, b


# the command line's sampling options: the fields of cascade.model.SamplingConfig they set
SAMPLING_OPTIONS = (
    "candidates",
    "top_candidates",
    "quick_top_candidates",
    "sample_steps",
    "lower_steps",
    "repair_rounds",
    "repair_samples",
    "replan_rounds",
    "attempts",
    "attempt_views",
    "observed_guidance",
    "check_margin",
    "check_image",
    "check_spacing",
    "check_mesh",
    "search_spheres",
    "fallback_looks",
    "fallback_planner",
)


def _on_off(text: str) -> bool:
    """``on``/``off`` (also true/false, yes/no, 1/0) -> bool, for argparse."""
    v = text.strip().lower()
    if v in ("on", "true", "yes", "1"):
        return True
    if v in ("off", "false", "no", "0"):
        return False
    raise argparse.ArgumentTypeError(f"expected on or off, got {text!r}")


def _int_list(text: str) -> tuple[int, ...]:
    """Comma-separated positive integers, for argparse."""
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers as A,B[,C], got {text!r}") from None
    if any(v < 1 for v in values):
        raise argparse.ArgumentTypeError(f"steps must be positive, got {text!r}")
    return values


def _non_negative_int(text: str) -> int:
    """An integer >= 0, for argparse."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return v


def _non_negative(text: str) -> float:
    """A finite number >= 0, for argparse."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def sampling_overrides(a) -> dict:
    """The sampling settings the user gave (the one place the command line builds them);
    each learned planner applies them over its checkpoint's own. Checked here, so that a bad
    value is an input error before any planning starts."""
    given = {k: getattr(a, k) for k in SAMPLING_OPTIONS if getattr(a, k, None) is not None}
    if given:
        from cdmp.cascade.model import SamplingConfig

        for k, v in given.items():
            try:
                SamplingConfig().override({k: v})
            except ValueError as e:
                raise InputError(None, str(e), field="--" + k.replace("_", "-")) from None
    return given


def _options(a):
    """The command line's :class:`~cdmp.planning.PlannerOptions` (one place for all)."""
    from cdmp.planning import PlannerOptions

    if not a.time_limit > 0:
        raise InputError(None, f"must be > 0 seconds (inf: no budget), got {a.time_limit}",
                         field="--time-limit")  # fmt: skip
    return PlannerOptions(
        time_limit=a.time_limit,
        checkpoint=getattr(a, "checkpoint", None),
        device=getattr(a, "device", None),
        sampling=sampling_overrides(a),
        collision_check=getattr(a, "collision_check", "observed"),
        guidance=getattr(a, "guidance", None),
    )


def _planners(names: str, a):
    from cdmp.planners import make_planner

    opts = _options(a)
    out = {}
    for name in [n.strip() for n in names.split(",") if n.strip()]:
        try:
            out[name] = make_planner(name, opts)
        except KeyError as e:
            raise InputError(None, e.args[0], field="--planner") from None
    if not out:
        raise InputError(None, "no planner named", field="--planner")
    return out


def _console():
    """A rich console for the results tables: a log or a pipe gets the whole table, not one
    cut to 80 columns (a terminal keeps its own width)."""
    from rich.console import Console

    return Console(width=None if sys.stdout.isatty() else 132)


def cmd_bench(a) -> int:
    from cdmp.evaluation.bench import bench, results_table, stages_table
    from cdmp.experts.ompl_planner import seed_ompl
    from cdmp.io import save_plans, save_results

    ps, _robot, _bad = _load_checked(a.problems, a.strict, a)
    planners = _planners(a.planner, a)
    if a.ray is not None and a.robot_urdf:
        raise InputError(None, "Ray workers read the problem file: name the arm there "
                         "(robot \"arm\", robot_params.urdf; see cdmp problems --domain arm)",
                         field="--robot-urdf")  # fmt: skip
    if a.ray is not None:
        from cdmp.evaluation.bench import bench_ray

        names = list(planners)
        results, plans = bench_ray(ps, names, _options(a), a.ray, a.workers,
                                   str(a.problems), a.seed, a.timeout,
                                   budget_s=a.time_limit)  # fmt: skip
    else:
        seed_ompl(a.seed)
        bars: list = []
        factory = _bar_factory(bars, "bench")
        results, plans = bench(
            ps,
            planners,
            problems_file=str(a.problems),
            seed=a.seed,
            timeout=a.timeout,
            progress_factory=factory,
            budget_s=a.time_limit,
        )
        for b in bars:
            b.close()
    if a.out:
        save_results(a.out, results)
    if a.plans_dir:
        for name, pl in plans.items():
            save_plans(Path(a.plans_dir) / f"{name}.plans.json", name, str(a.problems), pl)
    con = _console()
    con.print(results_table(results))
    stages = stages_table(results)
    if stages is not None:
        con.print(stages)
    return 0


def cmd_plan(a) -> int:
    from cdmp.evaluation.bench import run_planner
    from cdmp.experts.ompl_planner import seed_ompl
    from cdmp.io import save_plans

    ps, _robot, bad = _load_checked(a.problems, not a.allow_invalid, a)
    timing = _timing(_robot, a) if a.timed else None  # bad values refused before planning
    planner = next(iter(_planners(a.planner, a).values()))
    seed_ompl(a.seed)
    with _progress(len(ps), f"plan {a.planner}") as bar:
        rows, plans = run_planner(planner, ps, a.seed, skip=bad, progress=bar.update)
    timed = "" if timing is None else _time_plans(ps, _robot, plans, *timing)
    save_plans(a.out, a.planner, str(a.problems), plans)
    ok = sum(bool(r.get("success")) for r in rows)
    print(f"wrote {len(plans)} plans to {a.out} ({ok}/{len(rows) - len(bad)} succeed){timed}")
    return 0


def _timing(robot, a):
    """``--speed-scale``, ``--timed-dt`` -> ``(TimingLimits, TimingConfig)``."""
    from cdmp.robots.timing import TimingConfig

    try:
        return robot.timing_limits.scaled(a.speed_scale), TimingConfig(dt=a.timed_dt)
    except ValueError as e:
        field = "--speed-scale" if "speed" in str(e) else "--timed-dt"
        raise InputError(None, str(e), field=field) from None


def _time_plans(ps, robot, plans, limits, cfg) -> str:
    """``cdmp plan --timed``: each found plan given times under the robot's limits and checked
    along its timed path against the problem's obstacles; -> a summary for the last line."""
    import numpy as np

    from cdmp.robots.timing import time_parameterize

    by_id = {p.id: p for p in ps.problems}
    durations, free = [], 0
    found = [(pid, r) for pid, r in plans if r.trajectory is not None]
    with _progress(len(found), "time plans") as bar:
        for pid, r in found:
            r.timed = time_parameterize(r.trajectory, limits, cfg, robot.bind(by_id[pid].obstacles))
            durations.append(r.timed.duration)
            free += bool(r.timed.collision_free)
            bar.update()
    if not durations:
        return "; no plan to time"
    return (
        f"; timed {len(durations)} (median {float(np.median(durations)):.2f} s, "
        f"{free} free along the timed path)"
    )


def cmd_train(a) -> int:
    from cdmp.training.loop import end_distributed, maybe_init_distributed

    maybe_init_distributed()  # under torchrun: data-parallel, global batch
    rc = _train(a)  # a rank that fails leaves at once (no barrier): torchrun stops the others
    end_distributed()
    return rc


def _train(a) -> int:
    import time

    from cdmp.cascade.train import train_cascade, train_config_from_args
    from cdmp.training.loop import maybe_init_distributed

    if a.init is not None:
        from cdmp.planning import resolve_checkpoint

        a.init = resolve_checkpoint(a.init, field="--init")
    if a.method != "cascade":
        from cdmp.baselines.train import train_baseline

        return train_baseline(a)
    if a.level_steps is not None and len(a.level_steps) not in (2, 3):
        raise InputError(None, f"a cascade has 2 or 3 levels, got {len(a.level_steps)} steps "
                         "(one level: --method diffuser)", field="--level-steps")  # fmt: skip
    tcfg = train_config_from_args(a)
    t0 = time.perf_counter()
    train_cascade(a.data, a.out, tcfg, device=a.device)
    if maybe_init_distributed()[0] == 0:
        took = time.perf_counter() - t0
        print(f"trained a {tcfg.levels}-level cascade into {a.out} in {took:.0f} s")
    return 0


def _merge_results(paths: list[str], problems: str) -> dict:
    """Several ``cdmp bench`` results on the same problems -> one, planners side by side
    (benches of disjoint planner lists can run at once, one per core)."""
    from cdmp.io import load_results

    merged: dict = {}
    for p in paths:
        r = load_results(p)
        if Path(r.get("problems_file") or "").name != Path(problems).name:
            raise InputError(p, f"made on {r.get('problems_file')!r}, not {problems!r}",
                             field="problems_file")  # fmt: skip
        if not merged:
            merged = {k: v for k, v in r.items() if k != "planners"} | {"planners": {}}
        elif r["n_problems"] != merged["n_problems"]:
            raise InputError(p, f"{r['n_problems']} problems, not {merged['n_problems']}",
                             field="n_problems")  # fmt: skip
        merged["planners"].update(r["planners"])
    return merged


def cmd_report(a) -> int:
    from cdmp.evaluation.bench import bench, results_table
    from cdmp.evaluation.report import ALL, write_report
    from cdmp.experts.ompl_planner import seed_ompl

    if a.results:
        results = _merge_results(a.results.split(","), a.problems)
    else:
        ps, _robot, _bad = _load_checked(a.problems, False)
        if a.max:
            ps.problems = ps.problems[: a.max]
        names = a.planner or ",".join(ALL)
        planners = _planners(names, a)
        seed_ompl(a.seed)
        bars: list = []
        factory = _bar_factory(bars, "report")
        results, _plans = bench(
            ps, planners, problems_file=str(a.problems), seed=a.seed, progress_factory=factory
        )
        for b in bars:
            b.close()
    curves = json.loads(Path(a.curves).read_text()) if a.curves else None
    robot = results.get("robot")
    if robot is None and a.problems:  # results written before they named their robot
        from cdmp.io import load_problems

        robot = load_problems(a.problems).robot
    md = write_report(results, a.out, curves, robot)
    _console().print(results_table(results))
    print(f"wrote {md}")
    return 0


def cmd_show(a) -> int:
    from cdmp.evaluation.plots import show_problems
    from cdmp.io import load_plans, load_problems

    ps = load_problems(a.problems)
    plans = {}
    for p in a.plans or []:
        name, pl = load_plans(p, len(ps.problems[0].start))
        plans[name] = pl
    if str(a.out).endswith(".html"):
        if ps.robot != "panda":
            raise InputError(a.out, "the HTML viewer draws panda problems; use .png", field="--out")
        from cdmp.evaluation.viewer import write_viewer

        write_viewer(ps, a.out, plans, max_problems=a.max)
    elif str(a.out).endswith(".gif"):
        if ps.robot != "disk2d" or not plans:
            raise InputError(
                a.out, "an animation is of 2D problems with --plans; for the Panda use .html",
                field="--out",
            )  # fmt: skip
        from cdmp.evaluation.plots import animate_problems_2d

        animate_problems_2d(ps, a.out, plans, max_problems=min(a.max, 4))
    else:
        show_problems(ps, a.out, plans, max_problems=a.max)
    print(f"wrote {a.out}")
    return 0


def cmd_check(a) -> int:
    ps, _robot, bad = _load_checked(a.problems, a.strict, a)
    print(
        f"{a.problems}: {len(ps)} {ps.robot} problems, well formed; "
        f"{len(bad)} with an invalid start or goal"
    )
    for pid, why in list(bad.items())[:20]:
        print(f"  {pid}: {why}")
    return 0


def cmd_import(a) -> int:
    from cdmp.io import save_problems

    if a.format != "moveit":
        raise InputError(None, f"unknown format {a.format!r} (moveit)", field="format")
    from cdmp.importers.moveit import import_moveit

    ps = import_moveit(a.dir, a.tag)
    save_problems(a.out, ps)
    n_obs = sum(len(p.obstacles) for p in ps.problems)
    print(f"wrote {len(ps)} panda problems ({n_obs} obstacles) from {a.dir} to {a.out}")
    return 0


def cmd_demo(a) -> int:
    from cdmp.evaluation.bench import bench, results_table, stages_table
    from cdmp.evaluation.plots import show_problems
    from cdmp.experts.ompl_planner import seed_ompl
    from cdmp.io import load_problems, save_plans, save_results

    src = _bundled("nav2d-demo.json")
    ps = load_problems(src)
    a.time_limit = 1.0  # each planner's budget per problem (the learned ones' whole plan)
    a.checkpoint = None  # the bundled checkpoint
    planners = _planners(a.planner, a)
    seed_ompl(a.seed)
    out = Path(a.out)
    results, plans = bench(ps, planners, problems_file=str(src), seed=a.seed, budget_s=a.time_limit)
    save_results(out / "results.json", results)
    per = {}
    for name, pl in plans.items():
        save_plans(out / f"{name}.plans.json", name, str(src), pl)
        per[name] = dict(pl)
    show_problems(ps, out / "demo.png", per, title="cdmp demo: bundled nav2d problems")
    con = _console()
    con.print(results_table(results, title=f"cdmp demo: {len(ps)} bundled nav2d problems"))
    stages = stages_table(results)
    if stages is not None:
        con.print(stages)
    print(f"wrote {out / 'demo.png'}, {out / 'results.json'}")
    return 0


# ---------------------------------------------------------------------------------------------
# parser
# ---------------------------------------------------------------------------------------------


def _learned_options(s) -> None:
    g = s.add_argument_group("learned diffusion planners")
    g.add_argument("--device", default=None, help="default: cuda if present, else cpu")
    g.add_argument(
        "--candidates",
        type=int,
        default=None,
        help="plans sampled per problem in one batch (best one kept)",
    )
    g.add_argument(
        "--top-candidates",
        type=int,
        default=None,
        help="top-level plans screened per problem before the best are refined",
    )
    g.add_argument(
        "--quick-top-candidates",
        type=int,
        default=None,
        help="a first, cheaper draw screening this many top-level plans; done when one of "
        "its candidates passes the check, else the draws go on as set (0: none; default: the "
        "checkpoint's)",
    )
    g.add_argument("--sample-steps", type=int, default=None, help="DDIM steps per level")
    g.add_argument(
        "--lower-steps",
        type=int,
        default=None,
        help="DDIM steps of the levels below the top (0: --sample-steps; repair keeps it)",
    )
    g.add_argument(
        "--repair-rounds",
        type=int,
        default=None,
        help="rounds of lowest-level repair; 0 repairs nothing (default: the checkpoint's)",
    )
    g.add_argument(
        "--repair-samples", type=int, default=None, help="lowest-level samples per repaired window"
    )
    g.add_argument(
        "--check-image",
        type=int,
        default=None,
        help="2D: pixels a side of the image the observation check renders (0: the "
        "network's input; default: the checkpoint's)",
    )
    g.add_argument(
        "--check-spacing",
        type=float,
        default=None,
        help="point clouds: spacing (m) of the even grid of surface points (edges and corners "
        "included) the observation check looks at the scene with (0: the network's input "
        "cloud; default: the checkpoint's); it lets nothing through, each sphere asking for "
        "what the grid needs on top of --check-margin, every motion certified",
    )
    g.add_argument(
        "--check-mesh",
        type=_on_off,
        default=None,
        metavar="{on,off}",
        help="point clouds, a robot whose spheres cover its meshes (MoveIt's Panda): what the "
        "spheres flag against the check's grid is settled by the mesh triangles they hold, "
        "against each grid point's supporting plane (default: the checkpoint's; off)",
    )
    g.add_argument(
        "--search-spheres",
        default=None,
        choices=["urdf", "fitted", ""],
        help="with --check-mesh on: the spheres the fallback's tree search checks with instead "
        "of the full check (urdf: the spherized URDF's, tight, promising nothing; '': the "
        "check's own); its path is certified by the full check (default: the checkpoint's: '')",
    )
    g.add_argument(
        "--check-margin",
        type=float,
        default=None,
        help="clearance the observation check asks for; with the check's own grid "
        "(--check-spacing > 0), the true clearance it keeps (default: the checkpoint's)",
    )
    g.add_argument(
        "--replan-rounds",
        type=int,
        default=None,
        help="cascade: after repair, re-plan what is still invalid with the whole cascade "
        "between the valid states around it, on windows that widen each round "
        "(default: the checkpoint's setting)",
    )
    g.add_argument(
        "--fallback-looks",
        type=int,
        default=None,
        help="cascade-fallback, 2D: the looks at the scene (the check's image, then each "
        "twice as fine) its grid search may take when the local re-plans fail; 0: none, "
        "RRT-Connect only (default: the checkpoint's setting, 3)",
    )
    g.add_argument(
        "--fallback-planner",
        default=None,
        metavar="PLANNER",
        help="cascade-fallback: the OMPL planner of its local and whole re-plans (rrt-connect, "
        "lbkpiece, ... or ompl:ClassName; default: the checkpoint's setting: lbkpiece for the "
        "bundled Panda checkpoint, rrt-connect otherwise)",
    )
    g.add_argument(
        "--attempts",
        type=int,
        default=None,
        help="fresh samples while the repaired plan still fails the observation check "
        "(default: the checkpoint's setting; planners without repair make one)",
    )
    g.add_argument(
        "--attempt-views",
        type=_on_off,
        default=None,
        metavar="on|off",
        help="2D images on a square frame: each attempt after the first draws on the map "
        "turned or mirrored by another of the frame's symmetries, the plan turned back "
        "(default: the checkpoint's setting, off in the bundled ones)",
    )
    g.add_argument(
        "--guidance",
        choices=("gt", "noisy"),
        default=None,
        help="cascade: guide the top level with the true geometry's collision "
        "gradient (gt), or that gradient with strong noise (noisy)",
    )
    g.add_argument(
        "--observed-guidance",
        type=float,
        default=None,
        metavar="W",
        help="cascade: step weight of the top level's guide away from the observed "
        "obstacles (an image's distance field; a point cloud's, for the robot's spheres), "
        "on half of the candidates; 0 turns it off (default: the checkpoint's)",
    )
    g.add_argument(
        "--collision-check",
        choices=("observed", "truth"),
        default="observed",
        help="what repair and candidate choice check against (default: what the robot observes)",
    )


def _arm_options(s) -> None:
    s.add_argument("--robot-urdf", default=None, metavar="FILE",
                   help="plan for this arm (a URDF; its meshes beside it) instead of the "
                   "problems' robot")  # fmt: skip
    s.add_argument(
        "--robot-srdf",
        default=None,
        metavar="FILE",
        help="the arm's SRDF: link pairs never checked for self-collision",
    )
    s.add_argument(
        "--robot-spheres",
        default=None,
        metavar="FILE",
        help="the arm's spherized URDF (default: spheres fitted to its meshes)",
    )


def _ray_option(s, what: str) -> None:
    s.add_argument(
        "--ray",
        nargs="?",
        const="local",
        default=None,
        metavar="ADDRESS",
        help=f"{what}: on the Ray cluster at ADDRESS, or without it on a local one of "
        "--workers CPUs (pip install 'cdmp[cluster]')",
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cdmp", description="Neural motion planning with cascaded diffusion models."
    )
    from cdmp import __version__

    p.add_argument("--version", action="version", version=f"cdmp {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp):
        sp.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
        return sp

    s = common(sub.add_parser("problems", help="make a problem set (cdmp.problems/v1)"))
    s.add_argument("--domain", default="nav2d")
    s.add_argument("--num", type=int, required=True)
    s.add_argument("--out", required=True)
    s.add_argument(
        "--no-verify",
        action="store_true",
        help="skip the check that the expert solves each problem",
    )
    s.add_argument(
        "--verify-iterations",
        type=int,
        default=20_000,
        help="the solvability check's work budget (RRT-Connect iterations; not the clock, so "
        "the same command gives the same problems anywhere)",
    )
    s.add_argument(
        "--verify-time", type=float, default=0.5, help="(unused with --verify-iterations > 0)"
    )
    _arm_options(s)
    s.set_defaults(func=cmd_problems)

    s = common(sub.add_parser("generate", help="expert dataset (sharded, resumable)"))
    s.add_argument("--domain", default="nav2d")
    s.add_argument("--num", type=int, required=True)
    s.add_argument("--out", required=True)
    s.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    s.add_argument("--shard-size", type=int, default=500)
    s.add_argument("--overwrite", action="store_true")
    _ray_option(s, "run the shards as Ray tasks; the same bytes as a local run")
    s.add_argument(
        "--expert",
        default=None,
        help="OMPL planner for the labels (default rrt-connect: shortcut + smoothed); an "
        "optimising one (bit-star, aorrtc, rrt-star) uses all of --expert-time",
    )
    s.add_argument(
        "--expert-time",
        type=float,
        default=None,
        help="seconds per plan: a clock budget instead of the work budget (shards then depend "
        "on the machine's speed and load)",
    )
    s.add_argument(
        "--expert-iterations",
        type=int,
        default=None,
        help="the expert's work budget (planner iterations; default: the domain's)",
    )
    s.add_argument(
        "--hybrid",
        action="store_true",
        help="smooth labels: a smoothing spline per joint after resampling (lower jerk)",
    )
    s.add_argument(
        "--certify-each",
        action="store_true",
        help="certify every post-processing step of an expert plan, not only the final plan "
        "(how Panda datasets made before 2026-12-18 were made; 1.8x slower)",
    )
    s.set_defaults(func=cmd_generate)

    s = common(sub.add_parser("bench", help="run planners side by side, write cdmp.results/v1"))
    s.add_argument("--problems", required=True)
    s.add_argument("--planner", default="rrt-connect", help="comma-separated planner names")
    s.add_argument("--out", default=None)
    s.add_argument("--plans-dir", default=None, help="also write each planner's plans here")
    s.add_argument("--checkpoint", default=None)
    s.add_argument("--time-limit", type=float, default=1.0, help=TIME_LIMIT_HELP)
    s.add_argument(
        "--timeout",
        type=float,
        default=None,
        help="a plan slower than this (s) counts as a failure",
    )
    s.add_argument(
        "--strict",
        action="store_true",
        help="an invalid start/goal is an input error (exit 2), not skipped",
    )
    _ray_option(s, "split the problems over Ray workers and merge one results file")
    s.add_argument("--workers", type=int, default=None, help="with --ray: local CPUs")
    _learned_options(s)
    _arm_options(s)
    s.set_defaults(func=cmd_bench)

    s = common(sub.add_parser("train", help="train a cascade (or --method a learned baseline)"))
    s.add_argument("--data", required=True, help="a `cdmp generate` folder")
    s.add_argument("--out", required=True, help="run folder (resumes if it exists)")
    s.add_argument(
        "--method", default="cascade", choices=("cascade", "diffuser", "hdiffuser", "mpinets")
    )
    s.add_argument(
        "--reuse-top",
        default=None,
        help="hdiffuser: start from this cascade run's trained top level (the two "
        "are trained the same way, independently of the lower level)",
    )
    s.add_argument(
        "--init",
        default=None,
        metavar="CHECKPOINT",
        help="start from this checkpoint's weights (fine-tuning on new data: the same "
        "architecture): a run folder or a bundled name (panda-cascade, panda-mpinets, ...)",
    )
    s.add_argument(
        "--levels",
        type=int,
        default=None,
        choices=(2, 3),
        help="cascade levels (default 2, or as many as --level-steps gives)",
    )
    s.add_argument(
        "--level-steps",
        type=_int_list,
        default=None,
        metavar="N1,N2[,N3]",
        help="cascade: each level's sub-sampling step, lowest first (default 1,8 for two "
        "levels): the top level plans T/N_K + 1 states (1,4: 17 of a 65-state plan, "
        "against 9 for 1,8); each must divide the next and T",
    )
    s.add_argument("--steps", type=int, default=3000, help="training steps per level")
    s.add_argument(
        "--points",
        type=_int_pair,
        default=None,
        metavar="SCENE,ROBOT",
        help="panda: obstacle and robot points per observation (default 4096,2048 as MπNets)",
    )
    s.add_argument(
        "--pointnet",
        type=_int_triple,
        default=None,
        metavar="C1,C2,K",
        help="panda: PointNet++ centres of its two set-abstraction layers and neighbours "
        "per centre (default 256,64,32; fewer are cheaper on a CPU)",
    )
    s.add_argument(
        "--loss-points",
        type=int,
        default=None,
        metavar="N",
        help="mpinets on the panda: fixed surface points of its point-match and collision "
        "losses (default 1024 as MπNets; fewer are cheaper on a CPU)",
    )
    s.add_argument(
        "--top-steps",
        type=int,
        default=None,
        help="steps of the top level (default: --steps); more than a finished run "
        "had extends it from its checkpoint",
    )
    s.add_argument(
        "--collision-hinge",
        default="relative",
        choices=("relative", "plain"),
        help="cascade levels: the collision loss asks no more clearance than the expert's "
        "own plan has at the same point (relative, the default), or radius + margin "
        "everywhere (plain, as before 2026-12-18)",
    )
    s.add_argument(
        "--augment",
        default="none",
        choices=("none", "d4"),
        help="cascade levels on 2D images: d4 turns each training problem by a random "
        "quarter turn and mirrors it or not (image and plan alike; exact on a square "
        "frame), none trains on the maps as drawn (the default)",
    )
    s.add_argument(
        "--local-features",
        type=_non_negative_int,
        default=0,
        metavar="C",
        help="cascade levels on 2D images: the image encoder also makes a map of C channels "
        "that each level reads at its states' positions (what lies around each state, not "
        "only the whole map's summary); with --init from a checkpoint without them, the new "
        "inputs start at zero (default 0: none, the paper's)",
    )
    s.add_argument(
        "--detour-power",
        type=_non_negative,
        default=0.0,
        metavar="P",
        help="cascade levels: each training problem drawn in proportion to its expert "
        "plan's detour (path length / straight distance, capped at 4) to the power P: "
        "winding routes more often (default 0: every problem alike)",
    )
    s.add_argument("--batch-size", type=int, default=256)
    s.add_argument("--lr", type=float, default=5e-4)
    s.add_argument("--limit", type=int, default=None, help="use only the first N trajectories")
    s.add_argument(
        "--snapshot-every",
        type=int,
        default=0,
        help="keep EMA snapshots every N steps (learning curves)",
    )
    s.add_argument("--device", default=None, help="default: cuda if present, else cpu")
    s.add_argument(
        "--precision",
        default="auto",
        choices=("auto", "fp32", "bf16", "fp16"),
        help="the loss under autocast: auto = bf16 on a GPU that has it (fp16 with "
        "gradient scaling on one that does not), fp32 on the CPU",
    )
    s.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="processes drawing batches ahead of the model (pinned memory on CUDA); "
        "default: up to 4 on CUDA, 0 on the CPU (the same batches either way)",
    )
    s.set_defaults(func=cmd_train)

    s = common(sub.add_parser("plan", help="plan a problem set, write cdmp.plans/v1"))
    s.add_argument("--problems", required=True)
    s.add_argument(
        "--timed",
        action="store_true",
        help="also write each plan with times, velocities and accelerations under the "
        "robot's joint limits (toppra), checked along the timed path",
    )
    s.add_argument("--timed-dt", type=float, default=0.01, help="sampling period, s")
    s.add_argument(
        "--speed-scale",
        type=float,
        default=1.0,
        help="fraction of the robot's speed for --timed (velocity x s, acceleration x s^2, "
        "jerk x s^3)",
    )
    s.add_argument("--planner", default="rrt-connect")
    s.add_argument("--checkpoint", default=None)
    s.add_argument("--out", required=True)
    s.add_argument("--time-limit", type=float, default=1.0, help=TIME_LIMIT_HELP)
    s.add_argument(
        "--allow-invalid",
        action="store_true",
        help="skip problems with an invalid start/goal instead of failing",
    )
    _learned_options(s)
    _arm_options(s)
    s.set_defaults(func=cmd_plan)

    s = common(
        sub.add_parser(
            "report", help="all planners on the same problems: the paper's tables and figures"
        )
    )
    s.add_argument("--problems", required=True)
    s.add_argument("--out", required=True)
    s.add_argument("--planner", default=None, help="default: every planner of the tables")
    s.add_argument(
        "--checkpoint",
        default=None,
        help="name=RUN,... per learned planner (default: the bundled checkpoints)",
    )
    s.add_argument("--time-limit", type=float, default=0.5)
    s.add_argument("--max", type=int, default=None, help="only the first N problems")
    s.add_argument("--curves", default=None, help="learning-curve JSON {name: [[step, rate]]}")
    s.add_argument(
        "--results",
        default=None,
        help="R1.json,R2.json,...: write the report from these `cdmp bench` results (on the "
        "same --problems) instead of running the planners",
    )
    _learned_options(s)
    s.set_defaults(func=cmd_report)

    s = common(
        sub.add_parser(
            "show",
            help="draw problems and plans (.png; 2D .gif: the plans played at their speed; "
            "panda .html: an interactive viewer that plays them)",
        )
    )
    s.add_argument("problems")
    s.add_argument("--plans", action="append", help="a cdmp.plans/v1 file (repeatable)")
    s.add_argument("--out", required=True)
    s.add_argument("--max", type=int, default=16)
    s.set_defaults(func=cmd_show)

    s = common(sub.add_parser("check", help="validate a problems file"))
    s.add_argument("problems")
    s.add_argument("--strict", action="store_true")
    _arm_options(s)
    s.set_defaults(func=cmd_check)

    s = common(sub.add_parser("import", help="read another tool's problems into cdmp.problems/v1"))
    s.add_argument("format", choices=("moveit",), help="moveit: scene + request YAML pairs")
    s.add_argument("dir", help="a folder of scene*.yaml / request*.yaml pairs")
    s.add_argument("--out", required=True)
    s.add_argument("--tag", default=None, help="a tag for every problem (e.g. the scene family)")
    s.set_defaults(func=cmd_import)

    s = common(sub.add_parser("demo", help="the main job on the bundled defaults"))
    s.add_argument("--out", default="demo-out")
    s.add_argument("--planner", default="cascade,cascade-norepair,rrt-connect")
    s.set_defaults(func=cmd_demo)
    return p


def _quiet_exit() -> None:
    """OMPL's nanobind bindings report 'leaked' objects at interpreter exit; they are freed by
    the OS anyway, and the report would look like an error to a user."""
    import atexit

    def hush():
        try:
            sys.stderr.flush()
            fd = os.open(os.devnull, os.O_WRONLY)
            os.dup2(fd, 2)
        except OSError:
            pass

    atexit.register(hush)


class Terminated(KeyboardInterrupt):
    """SIGTERM (a scheduler's pre-emption, `timeout`, torchrun stopping a rank): unwound as
    an interrupt is, so that worker pools are stopped and finished work is kept."""


@contextmanager
def _sigterm_as_interrupt():
    """While a command runs, SIGTERM raises :class:`Terminated` (main thread only); the
    previous handler is put back after."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def raise_terminated(signum, frame):
        raise Terminated()

    previous = signal.signal(signal.SIGTERM, raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    if "ompl" in sys.modules or a.command in ("problems", "generate", "bench", "plan", "demo"):
        _quiet_exit()
    try:
        with _sigterm_as_interrupt():
            rc = a.func(a)
        sys.stdout.flush()  # here, so that a closed pipe is caught below
        return rc
    except BrokenPipeError:  # `cdmp check F.json | head`: the reader has all it wanted
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
        return 0
    except InputError as e:
        print(f"cdmp: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ValueError as e:  # a bad option value that reached a config's validation
        if os.environ.get("CDMP_DEBUG"):
            raise
        print(f"cdmp: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt as e:
        what = "terminated" if isinstance(e, Terminated) else "interrupted"
        print(f"cdmp: {what} (finished work is kept; rerun to resume)", file=sys.stderr)
        return 143 if isinstance(e, Terminated) else 130


if __name__ == "__main__":
    sys.exit(main())
