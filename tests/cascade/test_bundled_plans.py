"""The bundled disk2d cascade, run through the planner registry, makes the plans it made
before the code around it was restructured (recorded in golden/), and its sampling
overrides mean what they say."""

import hashlib
import json
import math
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from cdmp.evaluation.bench import run_planner
from cdmp.io import load_problems
from cdmp.planners import PlannerOptions, make_planner
from cdmp.planning import bundled_checkpoint

GOLDEN = Path(__file__).parent / "golden" / "nav2d-demo-seed0.json"
# the sampling the plans were recorded with, where the bundled checkpoint's differs now (its
# lower level samples in one step since, and its check renders a finer image of its own; the
# recording had every level at sample_steps and checked on the network's image, with no
# quick draw first)
RECORDED = {"lower_steps": 0, "check_image": 0, "check_margin": 0.01, "quick_top_candidates": 0}


def _demo():
    return load_problems(Path(str(resources.files("cdmp") / "assets" / "nav2d-demo.json")))


def _weights_sha256() -> str:
    h = hashlib.sha256()
    for f in sorted(Path(bundled_checkpoint("disk2d")).rglob("model.safetensors")):
        h.update(f.read_bytes())
    return h.hexdigest()


@pytest.mark.parametrize("name", ["cascade", "cascade-norepair"])
def test_bundled_cascade_makes_the_recorded_plans(name):
    golden = json.loads(GOLDEN.read_text())
    if golden["weights_sha256"] != _weights_sha256():
        pytest.fail(
            "the bundled disk2d weights changed since golden/ was recorded: rerun `cdmp plan "
            "--problems <bundled nav2d-demo.json> --planner NAME --seed 0` with the code of the "
            f"recording and write the trajectories into {GOLDEN.name}"
        )
    ps = _demo()
    # no time budget: what the plans are must not hang on how fast the machine is
    opts = PlannerOptions(time_limit=math.inf, sampling=RECORDED)
    rows, plans = run_planner(make_planner(name, opts), ps, seed=golden["seed"])
    want = golden["plans"][name]
    assert set(want) == {pid for pid, _ in plans}
    for pid, r in plans:
        assert r.trajectory is not None, pid
        np.testing.assert_allclose(r.trajectory, np.asarray(want[pid]), atol=1e-5, err_msg=pid)


def test_repair_rounds_zero_repairs_nothing():
    """With no repair, no re-planning and one draw, ``cascade`` is the one-shot ablation:
    nothing is repaired, and the plan is ``cascade-norepair``'s to the bit."""
    ps = _demo()
    ps.problems = [ps.problems[-1]]  # its first draw collides under the planner's check
    off = {"repair_rounds": 0, "replan_rounds": 0, "attempts": 1, "quick_top_candidates": 0}
    inf = math.inf  # no time budget: the test is about the counts, not the machine's speed
    _, none = run_planner(make_planner("cascade", PlannerOptions(inf, sampling=off)), ps)
    _, one_shot = run_planner(make_planner("cascade-norepair", PlannerOptions(inf)), ps)
    _, some = run_planner(
        make_planner("cascade", PlannerOptions(inf, sampling={**off, "repair_rounds": 1})), ps
    )
    rec = none[0][1].record
    assert rec.violations > 0, "the problem no longer needs repair: pick another"
    assert rec.repair_rounds == 0 and rec.repaired_windows == 0 and rec.replanned_windows == 0
    assert rec.violations_after == rec.violations
    np.testing.assert_array_equal(none[0][1].trajectory, one_shot[0][1].trajectory)
    # and one round does repair (so the zero above is the override's doing)
    assert some[0][1].record.repair_rounds == 1 and some[0][1].record.repaired_windows >= 1
    assert "repair" in some[0][1].record.stages and "repair" not in rec.stages


def test_overrides_do_not_touch_the_cached_checkpoint():
    """Two planners on one checkpoint with different overrides: each samples its own way
    (``--sample-steps`` used to write into the loaded cascade's config)."""
    a = make_planner("cascade", PlannerOptions(sampling={"sample_steps": 2}))
    b = make_planner("cascade", PlannerOptions())
    ca, cb = a.cascade_for("disk2d"), b.cascade_for("disk2d")
    assert ca.sampling.sample_steps == 2 and cb.sampling.sample_steps == 5
    assert ca.models is not cb.models or ca.sampling is not cb.sampling


def test_a_spent_time_budget_returns_the_best_plan_so_far_marked():
    """The problem whose first draw collides: with all the time it needs the cascade repairs
    it; with a budget spent before the first draw ends it returns that draw, marked, and no
    repair, re-planning or fallback runs."""
    ps = _demo()
    ps.problems = [ps.problems[-1]]
    _, full = run_planner(make_planner("cascade-fallback", PlannerOptions(math.inf)), ps)
    rec = full[0][1].record
    assert rec.out_of_time is None and rec.violations > 0 and "repair" in rec.stages
    for name in ("cascade", "cascade-fallback"):
        _, cut = run_planner(make_planner(name, PlannerOptions(time_limit=1e-4)), ps)
        r = cut[0][1]
        assert r.trajectory is not None and r.record.attempts == 1, name
        # the first step cut: refinement where the planner refines, else the draw after the
        # quick one (which repairs nothing)
        assert r.record.out_of_time == ("refine" if name == "cascade-fallback" else "attempts")
        assert r.record.detail["quick_draw"] == "failed"
        assert not {"refine", "repair", "replan", "fallback"} & set(r.record.stages), name
        assert r.record.violations_after == r.record.violations > 0


def test_the_quick_draw_settles_easy_problems_and_hands_hard_ones_on():
    """The bundled checkpoint draws from 16 top-level plans first: a problem it solves takes
    that one draw; the problem whose first draw collides goes on to the full draws (64
    screened, repaired); without it the record says nothing of it."""
    ps = _demo()
    sampling = {"quick_top_candidates": 16, "top_candidates": 64}
    _, plans = run_planner(make_planner("cascade", PlannerOptions(math.inf, sampling=sampling)),
                           ps)  # fmt: skip
    recs = {pid: r.record for pid, r in plans}
    hard = recs[ps.problems[-1].id]
    assert hard.detail["quick_draw"] == "failed" and hard.attempts >= 2
    assert "repair" in hard.stages and hard.violations_after < hard.violations
    easy = [r for r in recs.values() if r.detail["quick_draw"] == "passed"]
    assert easy and all(r.attempts == 1 and r.violations_after == 0 for r in easy)
    assert all("repair" not in r.stages for r in easy)
    off = PlannerOptions(math.inf, sampling={"quick_top_candidates": 0})
    _, plain = run_planner(make_planner("cascade", off), ps)
    assert all("quick_draw" not in r.record.detail for _, r in plain)


def test_a_spent_time_budget_stops_the_policy_rollout():
    ps = _demo()
    ps.problems = ps.problems[:1]
    _, cut = run_planner(make_planner("mpinets", PlannerOptions(time_limit=1e-4)), ps)
    _, full = run_planner(make_planner("mpinets", PlannerOptions(math.inf)), ps)
    assert cut[0][1].record.out_of_time == "rollout" and cut[0][1].record.steps == 0
    assert full[0][1].record.out_of_time is None and full[0][1].record.steps > 0


def test_a_problem_in_other_units_gets_the_same_plan_in_those_units():
    """The demo problem with every length × 5 (bounds [-5, 5]², radius 0.15): the cascade
    plans it in its training frame and maps the plan back, the same plan × 5."""
    from cdmp.robots import make_robot
    from cdmp.types import Box2D, Circle, Problem

    ps = _demo()
    ps.problems = ps.problems[:1]
    p = ps.problems[0]
    k = 5.0
    big = Problem(
        p.id,
        [Box2D(tuple(np.multiply(o.center, k)), tuple(np.multiply(o.size, k)), o.angle)
         if isinstance(o, Box2D) else Circle(tuple(np.multiply(o.center, k)), o.radius * k)
         for o in p.obstacles],
        p.start * k,
        p.goal * k,
    )  # fmt: skip
    planner = make_planner("cascade-norepair", PlannerOptions(math.inf))
    small = planner.plan(p, make_robot("disk2d", {"radius": 0.03}), np.random.default_rng(0))
    robot = make_robot("disk2d", {"radius": 0.03 * k}, np.array([[-k, -k], [k, k]]))
    planner.prepare(robot)
    scaled = planner.plan(big, robot, np.random.default_rng(0))
    np.testing.assert_allclose(scaled.trajectory, small.trajectory * k, atol=1e-5)
    assert scaled.record.detail["frame_scale"] == pytest.approx(1 / k)


def test_a_disk_too_large_for_the_checkpoint_is_refused_before_planning():
    from cdmp.io import InputError
    from cdmp.robots import make_robot

    planner = make_planner("cascade", PlannerOptions())
    with pytest.raises(InputError, match="robot_params.radius"):
        planner.prepare(make_robot("disk2d", {"radius": 0.1}))


def test_the_warm_up_problem_is_valid_for_every_robot_and_leaves_the_planner_as_it_was():
    """``prepare`` plans a made-up problem (a U open towards the start for a disk, in any
    workspace; a reach over a table for the Panda), valid for the robot, and the planner
    keeps its own options and sampling."""
    from cdmp.cascade.planner import warm_up_problem
    from cdmp.robots import Disk2D, make_robot

    for robot in (Disk2D(0.03), Disk2D(0.15, bounds=np.array([[-5.0, -3.0], [5.0, 3.0]])),
                  make_robot("panda")):  # fmt: skip
        p = warm_up_problem(robot)
        assert p is not None and len(p.obstacles) >= 1
        ends = np.stack([p.start, p.goal])
        assert robot.bind(p.obstacles).states_valid(ends).all()
        assert not robot.bind(p.obstacles).motions_valid(p.start[None], p.goal[None])[0] or (
            robot.name == "panda"
        )  # the disk's straight line is blocked
    planner = make_planner("cascade-fallback", PlannerOptions(time_limit=0.5))
    planner.prepare(Disk2D(0.03))
    assert planner.options.time_limit == 0.5
    assert planner.cascade_for("disk2d").sampling.candidates == 4


@pytest.mark.parametrize("checkpoint", [None, "disk2d-cascade-mixed"])
def test_the_warm_up_runs_every_step_of_the_plan_whatever_the_model(checkpoint):
    """The warm-up draws with one denoising step, so even a model that solves the made-up
    problem (the mixture's did, and its first real refinement then paid 1.3 s of imports
    out of a 1 s budget) fails there and refinement, repair, re-planning and the fallback
    all run once in ``prepare``."""
    from cdmp.robots import Disk2D

    planner = make_planner(
        "cascade-fallback", PlannerOptions(time_limit=1.0, checkpoint=checkpoint)
    )
    planner.prepare(Disk2D(0.03))
    ran = set(planner.warm_up_record.stages)
    assert {"refine", "repair", "replan", "fallback"} <= ran, ran


def test_the_bundled_panda_fallback_replans_with_lbkpiece():
    """The bundled Panda checkpoint's fallback re-plans with LBKPIECE1 (its ``cascade.json``:
    it solved more of the hard problems in the budget than RRT-Connect, docs/panda.md); the
    2D checkpoints keep RRT-Connect (no change measured there)."""
    from cdmp.robots import Disk2D, make_robot

    planner = make_planner("cascade-fallback", PlannerOptions(time_limit=1.0))
    planner.prepare(make_robot("panda"))
    planner.prepare(Disk2D(0.03))
    assert planner.cascade_for("panda").sampling.fallback_planner == "lbkpiece"
    assert planner.cascade_for("disk2d").sampling.fallback_planner == "rrt-connect"


def test_attempts_in_other_views_draw_on_the_turned_map_and_plan_in_the_map_as_drawn(
    monkeypatch,
):
    """``attempt_views``: the first draw in the map as drawn, each later attempt with the
    image, start and goal turned or mirrored by the next symmetry of VIEW_ORDER (the network
    sees them so); the plan comes back in the map as drawn, from start to goal, and the
    check's verdict is on it there. Off, every draw sees the map as drawn."""
    from cdmp.cascade.model import Cascade
    from cdmp.cascade.planner import VIEW_ORDER
    from cdmp.learned.observe import observe, observed_checker, violations
    from cdmp.learned.symmetry import D4
    from cdmp.robots import make_robot

    ps = _demo()
    hard = ps.problems[-1]
    robot = make_robot(ps.robot, ps.robot_params, ps.bounds)
    starts = []
    real = Cascade.plan_normalised

    def spy(self, feats, s, g, *a, **k):
        starts.append(s.detach().cpu().numpy().reshape(-1).copy())
        return real(self, feats, s, g, *a, **k)

    monkeypatch.setattr(Cascade, "plan_normalised", spy)
    sampling = {"attempts": 3, "quick_top_candidates": 0, "repair_rounds": 0,
                "replan_rounds": 0, "top_candidates": 4}  # fmt: skip
    for views in (False, True):
        starts.clear()
        p = make_planner(
            "cascade", PlannerOptions(math.inf, sampling={**sampling, "attempt_views": views})
        )
        p.prepare(robot)
        starts.clear()  # the warm-up's draws left out
        r = p.plan(hard, robot, np.random.default_rng(0))
        assert r.record.attempts >= 2
        s0 = starts[0]
        for k, s in enumerate(starts[: r.record.attempts]):
            turned = D4[VIEW_ORDER[k]] @ s0 if views else s0
            np.testing.assert_allclose(s, turned, atol=1e-6)
        np.testing.assert_allclose(r.trajectory[0], hard.start, atol=1e-9)
        np.testing.assert_allclose(r.trajectory[-1], hard.goal, atol=1e-9)
        # the check's verdict was on the plan in the map as drawn: the same check made
        # again counts the same violations on it
        c = p.cascade_for(robot.name)
        obs = observe(hard, robot, c.cfg, np.random.default_rng(0))
        sp = c.sampling
        check = observed_checker(obs, robot, c.cfg, sp.check_margin, hard, sp.check_image)
        assert int(violations(check, r.trajectory).sum()) == r.record.violations_after
