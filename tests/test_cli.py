import json

import pytest

from cdmp.cli import main

pytestmark = pytest.mark.ompl


def test_problems_plan_bench_show(tmp_path):
    probs = tmp_path / "p.json"
    assert (
        main(["problems", "--domain", "nav2d", "--num", "6", "--seed", "9", "--out", str(probs)])
        == 0
    )
    data = json.loads(probs.read_text())
    assert data["format"] == "cdmp.problems/v1" and len(data["problems"]) == 6
    plans = tmp_path / "plans.json"
    assert (
        main(["plan", "--problems", str(probs), "--planner", "rrt-connect", "--out", str(plans)])
        == 0
    )
    pl = json.loads(plans.read_text())
    assert pl["format"] == "cdmp.plans/v1" and all(r["trajectory"] for r in pl["plans"])
    res = tmp_path / "r.json"
    assert (
        main(
            [
                "bench",
                "--problems",
                str(probs),
                "--planner",
                "rrt-connect",
                "--out",
                str(res),
                "--plans-dir",
                str(tmp_path / "pd"),
            ]
        )
        == 0
    )
    assert json.loads(res.read_text())["planners"]["rrt-connect"]["success_rate"] == 1.0
    fig = tmp_path / "fig.png"
    assert main(["show", str(probs), "--plans", str(plans), "--out", str(fig)]) == 0
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_demo(tmp_path):
    assert main(["demo", "--out", str(tmp_path), "--planner", "rrt-connect"]) == 0
    assert (tmp_path / "demo.png").stat().st_size > 10_000
    r = json.loads((tmp_path / "results.json").read_text())
    assert r["planners"]["rrt-connect"]["success_rate"] == 1.0


def test_learned_planner_options_reach_the_planner(tmp_path):
    """`cdmp plan --planner cascade` with the bundled checkpoint and sampling options."""
    src = tmp_path / "p.json"
    assert main(["problems", "--num", "2", "--seed", "4", "--out", str(src)]) == 0
    out = tmp_path / "plans.json"
    assert (
        main(
            [
                "plan",
                "--problems",
                str(src),
                "--planner",
                "cascade",
                "--candidates",
                "2",
                "--top-candidates",
                "4",
                "--sample-steps",
                "3",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    rows = json.loads(out.read_text())["plans"]
    assert all(r["info"]["candidates"] == 2 and len(r["trajectory"]) == 65 for r in rows)
