import json

import numpy as np
import pytest

from cdmp.cli import main
from cdmp.evaluation.bench import bench, summarize
from cdmp.evaluation.metrics import score_trajectory
from cdmp.io import load_problems
from cdmp.planners import REGISTRY, PlannerOptions, make_planner
from cdmp.robots import Disk2D
from cdmp.types import Box2D, PlanResult, Problem

# Another generator's layout: bounds [0, 10] x [0, 4], a big robot, a wall with a gap (a
# corridor maze), circles only in one problem, no obstacles in another.
FOREIGN = {
    "format": "cdmp.problems/v1",
    "robot": "disk2d",
    "robot_params": {"radius": 0.2},
    "bounds": [[0.0, 0.0], [10.0, 4.0]],
    "problems": [
        {
            "id": "maze",
            "tags": ["other-generator"],
            "obstacles": [
                {"type": "box", "center": [3.0, 1.5], "size": [0.1, 3.0]},
                {"type": "box", "center": [6.0, 2.5], "size": [0.1, 3.0]},
                {"type": "box", "center": [8.0, 2.0], "size": [0.3, 0.3], "angle": 0.7},
            ],
            "start": [1.0, 1.0],
            "goal": [9.0, 3.0],
        },
        {
            "id": "pillars",
            "obstacles": [
                {"type": "circle", "center": [5.0, y], "radius": 0.3} for y in (0.5, 1.6, 2.7)
            ],
            "start": [4.0, 2.0],
            "goal": [6.0, 2.0],
        },
        {"id": "empty", "obstacles": [], "start": [0.5, 0.5], "goal": [9.5, 3.5]},
    ],
}


@pytest.fixture
def foreign(tmp_path):
    f = tmp_path / "foreign.json"
    f.write_text(json.dumps(FOREIGN))
    return f


@pytest.mark.ompl
def test_bench_on_a_foreign_problem_file(foreign, tmp_path):
    out = tmp_path / "r.json"
    assert (
        main(
            [
                "bench",
                "--problems",
                str(foreign),
                "--planner",
                "rrt-connect,rrt-star",
                "--time-limit",
                "0.3",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    r = json.loads(out.read_text())
    assert r["format"] == "cdmp.results/v1" and r["n_problems"] == 3 and r["n_invalid"] == 0
    for name in ("rrt-connect", "rrt-star"):
        res = r["planners"][name]
        assert res["success_rate"] == 1.0, res["per_problem"]
        assert {"median_time_s", "p95_time_s", "median_path_length"} <= set(res)
        row = res["per_problem"][0]
        assert {
            "id",
            "success",
            "collision_free",
            "goal_reached",
            "within_limits",
            "time_s",
            "path_length",
        } <= set(row)


class Crasher:
    name = "crasher"

    def plan(self, problem, robot, rng):
        raise RuntimeError("boom")


class Teleporter:
    """Jumps straight to the goal: must fail wherever a wall is in between."""

    name = "teleport"

    def plan(self, problem, robot, rng):
        return PlanResult(np.stack([problem.start, problem.goal]))


def test_crash_is_a_failure_and_straight_line_through_wall_fails(foreign):
    ps = load_problems(foreign)
    r, plans = bench(ps, {"crasher": Crasher(), "teleport": Teleporter()})
    assert r["planners"]["crasher"]["success_rate"] == 0.0
    assert "boom" in r["planners"]["crasher"]["per_problem"][0]["error"]
    rows = {row["id"]: row for row in r["planners"]["teleport"]["per_problem"]}
    assert not rows["maze"]["success"] and not rows["maze"]["collision_free"]
    assert not rows["pillars"]["success"]
    assert rows["empty"]["success"]


def test_scoring_rules():
    robot = Disk2D(0.03)
    wall = [Box2D((0.0, 0.0), (0.002, 1.0))]
    p = Problem("p", wall, np.array([-0.5, 0.0]), np.array([0.5, 0.0]))
    # states all free, but the motion between them crosses the wall
    s = score_trajectory(robot, p, np.array([[-0.5, 0.0], [0.5, 0.0]]))
    assert not s.success and not s.collision_free and s.goal_reached and "motions" in s.reason
    around = np.array([[-0.5, 0.0], [-0.5, 0.6], [0.5, 0.6], [0.5, 0.01]])
    s = score_trajectory(robot, p, around)
    assert s.success and s.path_length == pytest.approx(0.6 + 1.0 + 0.59)
    s = score_trajectory(robot, p, around[:-1])
    assert not s.success and not s.goal_reached
    s = score_trajectory(robot, p, around[1:])
    assert not s.starts_at_start and not s.success
    out = np.array([[-0.5, 0.0], [-0.5, 0.99], [0.5, 0.99], [0.5, 0.0]])
    s = score_trajectory(robot, p, out)
    assert not s.within_limits and not s.success
    assert not score_trajectory(robot, p, None).success


def test_summary_over_valid_problems_only():
    rows = [
        {"id": "a", "valid": False},
        {
            "id": "b",
            "success": True,
            "collision_free": True,
            "goal_reached": True,
            "time_s": 1.0,
            "path_length": 2.0,
        },
        {
            "id": "c",
            "success": False,
            "collision_free": False,
            "goal_reached": True,
            "time_s": 3.0,
            "path_length": 9.0,
        },
    ]
    s = summarize(rows)
    assert s["n_valid"] == 2 and s["success_rate"] == 0.5 and s["median_time_s"] == 2.0
    assert s["median_path_length"] == 2.0  # over successes
    assert s["passed_check"] == 0  # no record: a classical planner's rows


def test_plans_the_check_passed_and_the_truth_rejects_are_counted():
    def row(free, **rec):
        return {"success": free, "collision_free": free, "goal_reached": True, "time_s": 1.0,
                "path_length": 1.0, "record": {"violations_after": None, **rec}}  # fmt: skip

    rows = [
        row(True, violations_after=0),
        row(False, violations_after=0),  # passed, collides
        row(False, violations_after=3),  # the planner knew
        row(False, violations_after=3, fallback="whole"),  # the fallback's plan passed
        row(True, violations_after=2, fallback="failed"),
    ]
    s = summarize(rows)
    assert s["passed_check"] == 3 and s["passed_check_collides"] == 2


def test_success_within_the_budget_leaves_out_plans_made_late():
    def row(ok, t):
        return {"success": ok, "collision_free": ok, "goal_reached": True, "time_s": t,
                "path_length": 1.0}  # fmt: skip

    rows = [row(True, 0.2), row(True, 1.04), row(True, 1.2), row(False, 0.5),
            {**row(True, 9.0), "valid": False}]  # fmt: skip
    s = summarize(rows, budget_s=1.0)
    assert s["success_rate"] == 0.75 and s["budget_s"] == 1.0
    assert s["success_in_budget_rate"] == 0.5  # 1.04 s is within the slack, 1.2 s is not
    assert "success_in_budget_rate" not in summarize(rows)  # no budget given
    assert "success_in_budget_rate" not in summarize(rows, budget_s=float("inf"))


def test_registry_and_unknown_planner(capsys, foreign):
    assert "rrt-connect" in REGISTRY and "rrt-star" in REGISTRY
    assert make_planner("rrt-connect", PlannerOptions()).name == "rrt-connect"
    assert main(["bench", "--problems", str(foreign), "--planner", "nope"]) == 2
    assert "unknown planner" in capsys.readouterr().err


def test_show_draws_panda_problems_in_3d(tmp_path):
    from cdmp.evaluation.plots import show_problems
    from cdmp.scenes import make_domain
    from cdmp.types import PlanResult

    d = make_domain("panda-cubby")
    probs = [d.sample(2, i) for i in range(2)]
    plan = {probs[0].id: PlanResult(np.linspace(probs[0].start, probs[0].goal, 49))}
    out = tmp_path / "p.png"
    show_problems(d.problem_set(probs), out, {"straight": plan})
    assert out.stat().st_size > 10_000


def test_html_viewer_holds_every_state_of_the_plan(tmp_path):
    import json
    import re

    from cdmp.evaluation.viewer import write_viewer
    from cdmp.scenes import make_domain
    from cdmp.types import PlanResult

    d = make_domain("panda-tabletop")
    p = d.sample(2, 0)
    traj = np.linspace(p.start, p.goal, 5)
    out = tmp_path / "v.html"
    write_viewer(d.problem_set([p]), out, {"straight": {p.id: PlanResult(traj)}})
    data = json.loads(re.search(r"const S=(.*?);let yaw", out.read_text(), re.S).group(1))
    arm = data[0]["paths"]["straight"]["arm"]
    steps = int(np.ceil(np.abs(np.diff(traj, axis=0)).max(axis=1) / 0.05).clip(min=1).sum())
    assert len(arm) == steps + 1 and len(arm[0]) == 10  # densified for display; 10 points
    assert data[0]["wires"]


def test_html_viewer_plays_a_timed_plan_at_its_times(tmp_path):
    import json
    import re

    from cdmp.evaluation.viewer import FRAME_S, write_viewer
    from cdmp.robots.panda.robot import Panda
    from cdmp.robots.timing import time_parameterize
    from cdmp.scenes import make_domain
    from cdmp.types import PlanResult

    d = make_domain("panda-tabletop")
    p = d.sample(2, 0)
    traj = np.linspace(p.start, p.goal, 5)
    timed = time_parameterize(traj, Panda().timing_limits)
    out = tmp_path / "v.html"
    write_viewer(d.problem_set([p]), out, {"timed": {p.id: PlanResult(traj, timed=timed)}})
    data = json.loads(re.search(r"const S=(.*?);let yaw", out.read_text(), re.S).group(1))
    path = data[0]["paths"]["timed"]
    t = np.array(path["t"])
    assert path["timed"] and t[-1] == pytest.approx(timed.duration, abs=1e-4)
    assert np.diff(t)[:-1].min() >= FRAME_S - 1e-3 and len(path["arm"]) == len(t)


def test_html_viewer_keeps_a_hostile_id_a_string(tmp_path):
    import json
    import re

    from cdmp.evaluation.viewer import _PAGE, write_viewer
    from cdmp.scenes import make_domain

    d = make_domain("panda-tabletop")
    p = d.sample(2, 0)
    p.id = 'x</script><script>alert("hi")</script>&'
    out = tmp_path / "v.html"
    write_viewer(d.problem_set([p]), out)
    page = out.read_text()
    assert page.lower().count("</script") == _PAGE.lower().count("</script")
    data = json.loads(re.search(r"const S=(.*?);let yaw", page, re.S).group(1))
    assert data[0]["id"] == p.id


def test_check_into_a_closed_pipe_is_quiet(tmp_path, monkeypatch):
    """`cdmp check F.json | head`: the reader leaves; cdmp stops quietly (no traceback)."""
    import io
    import os
    import sys

    from cdmp.cli import main
    from cdmp.io import save_problems
    from cdmp.scenes.nav2d import make_problem_set

    f = tmp_path / "p.json"
    save_problems(f, make_problem_set(4, seed=3))
    read, write = os.pipe()
    os.close(read)  # the reader is gone: every write fails with EPIPE
    out = io.TextIOWrapper(os.fdopen(write, "wb"), line_buffering=True)
    monkeypatch.setattr(sys, "stdout", out)
    assert main(["check", str(f)]) == 0


def test_bench_reports_stage_times_of_learned_planners():
    from importlib import resources

    from cdmp.evaluation.bench import bench, stages_table
    from cdmp.io import load_problems

    ps = load_problems(str(resources.files("cdmp") / "assets" / "nav2d-demo.json"))
    ps.problems = ps.problems[:2]
    planners = {n: make_planner(n) for n in ("cascade-norepair", "rrt-connect")}
    res, plans = bench(ps, planners)
    learned = res["planners"]["cascade-norepair"]
    for stage in ("observe", "encode", "check", "sample-L2", "screen", "sample-L1"):
        assert learned["median_stage_s"][stage] > 0, stage
    assert "repair" not in learned["median_stage_s"]  # the one-shot ablation does not repair
    row = learned["per_problem"][0]
    assert row["record"]["candidates"] == 4 and row["record"]["attempts"] == 1
    # the stages account for the plan's time (nothing big goes untimed); the checkpoint was
    # loaded before the first plan (the planner's prepare), so no plan pays for it
    for _, r in plans["cascade-norepair"]:
        assert "load" not in r.record.stages
        assert 0.8 * r.time_s < sum(r.record.stages.values()) <= r.time_s
    assert list(res["planners"]["rrt-connect"]["median_stage_s"]) == ["plan"]
    table = stages_table(res)  # only the learned planner has stages to show: one column
    assert [c.header for c in table.columns] == ["stage", "cascade-norepair"]


def test_bench_over_ray_merges_one_results_file(tmp_path):
    """`cdmp bench --ray`: the problems split over two local Ray workers, one results file
    in the set's order, and a learned planner's plans as in a local run (each problem draws
    its own stream); skipped without the cluster extra."""
    ray = pytest.importorskip("ray")
    from importlib import resources

    from cdmp.evaluation.bench import bench, bench_ray
    from cdmp.io import load_problems

    ps = load_problems(str(resources.files("cdmp") / "assets" / "nav2d-demo.json"))
    ps.problems = ps.problems[:6]
    names = ["cascade-norepair", "rrt-connect"]
    try:
        res, plans = bench_ray(ps, names, PlannerOptions(), "local", 2, parts=2)
    finally:
        ray.shutdown()
    local, local_plans = bench(ps, {n: make_planner(n) for n in names})
    for n in names:
        rows = res["planners"][n]["per_problem"]
        assert [r["id"] for r in rows] == [p.id for p in ps.problems]
    for (i, a), (j, b) in zip(plans["cascade-norepair"], local_plans["cascade-norepair"]):
        assert i == j
        np.testing.assert_allclose(a.trajectory, b.trajectory, atol=1e-6)
    assert res["planners"]["rrt-connect"]["success_rate"] == 1.0


def test_table3_takes_the_unguided_planners_where_they_ran(tmp_path):
    """The paper's unguided column is `cascade-unguided` where it ran (on images the
    bundled `cascade` is guided by what it sees), else `cascade`; the table says which."""
    from cdmp.evaluation.report import write_tables

    def res(names):
        P = {n: {"success_rate": r, "median_time_s": 0.1, "p95_time_s": 0.2}
             for n, r in names.items()}  # fmt: skip
        return {"planners": P, "n_problems": 4, "n_invalid": 0, "robot": "disk2d"}

    both = {"cascade": 0.9, "cascade-unguided": 0.8, "cascade-gt": 0.85, "cascade-norepair": 0.7}
    t3 = write_tables(res(both), tmp_path).split("## Table 3")[1]
    row = [ln for ln in t3.splitlines() if ln.startswith("| cascade |")][0]
    assert row == "| cascade | 80.0 | 85.0 | – |" and "`cascade-unguided`" in t3
    assert [ln for ln in t3.splitlines() if ln.startswith("| no repair |")][0].startswith(
        "| no repair | 70.0 |"
    )
    md = write_tables(res({"cascade": 0.9}), tmp_path)
    t3 = md.split("## Table 3")[1]
    assert "| cascade | 90.0 | – | – |" in t3 and "`cascade`" in t3
    # a planner of the paper's tables that did not run keeps the paper's figure in view
    assert "| diffuser | not run | – | – | – | 82.4 |" in md.split("## Table 2")[0]
