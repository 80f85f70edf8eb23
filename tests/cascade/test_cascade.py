import csv

import numpy as np
import pytest
import torch

from cdmp.cascade.model import Cascade
from cdmp.cascade.planner import CascadePlanner, CascadeVariant
from cdmp.cascade.repair import invalid_segments, reference_variants, repair, repair_windows
from cdmp.cascade.train import CascadeTrainConfig, train_cascade
from cdmp.data.generate import GenerateConfig, generate
from cdmp.evaluation.metrics import score_trajectory
from cdmp.io import InputError
from cdmp.learned.observe import ImageChecker, TruthChecker, observe_image, violations
from cdmp.planners import PlannerOptions
from cdmp.planning import bundled_checkpoint
from cdmp.robots import Disk2D
from cdmp.types import Circle, Problem

pytestmark = pytest.mark.ompl
needs_bundle = pytest.mark.skipif(
    not __import__("os").path.exists(
        __import__("cdmp").__path__[0] + "/assets/checkpoints/disk2d-cascade/cascade.json"
    ),
    reason="no bundled checkpoint",
)


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny")
    generate(GenerateConfig(num=120, seed=3, shard_size=60), d, workers=1)
    return d


@pytest.mark.parametrize("levels", [2, 3])
def test_tiny_end_to_end(tiny_data, tmp_path, levels):
    cfg = CascadeTrainConfig(
        levels=levels,
        steps_per_level=100,
        batch_size=32,
        lr=1e-3,
        pool_problems=16,
        checkpoint_every=50,
        dims=(16, 32, 64),
    )
    train_cascade(tiny_data, tmp_path, cfg, progress=False)
    for k in range(1, levels + 1):
        rows = list(csv.DictReader(open(tmp_path / "train" / f"level-{k}" / "log.csv")))
        first, last = float(rows[0]["diffusion"]), float(rows[-1]["diffusion"])
        assert last < first, f"level {k}: loss {first} -> {last}"
    opts = PlannerOptions(checkpoint=str(tmp_path), sampling={"candidates": 2, "sample_steps": 3})
    planner = CascadePlanner("cascade", CascadeVariant(), opts)
    robot = Disk2D(0.03)
    p = Problem("x", [Circle((0.0, 0.0), 0.2)], np.array([-0.7, -0.6]), np.array([0.6, 0.7]))
    r = planner.plan(p, robot, np.random.default_rng(0))
    assert r.trajectory.shape == (65, 2)
    np.testing.assert_allclose(r.trajectory[0], p.start)
    np.testing.assert_allclose(r.trajectory[-1], p.goal)


def test_level_steps_give_the_top_level_more_states(tiny_data, tmp_path):
    """``level_steps=(1, 4)``: the top level plans 17 states of a 65-state plan and the lower
    level windows of 9; a run of the default steps (1, 8) is a valid ``init`` for it (the
    U-Nets do not depend on the horizon), and the cascade plans the whole 65 states; the run
    resumed with other steps is refused (its checkpoints would load into the other shape)."""
    small = dict(steps_per_level=3, batch_size=8, pool_problems=4, dims=(16, 32, 64))
    first = tmp_path / "s8"
    train_cascade(tiny_data, first, CascadeTrainConfig(**small), progress=False)
    cfg = CascadeTrainConfig(**small, level_steps=(1, 4), init=str(first))
    c = train_cascade(tiny_data, tmp_path / "s4", cfg, progress=False)
    assert c.cfg.steps == (1, 4) and c.cfg.horizon(2) == 17 and c.cfg.horizon(1) == 9
    opts = PlannerOptions(checkpoint=str(tmp_path / "s4"), sampling={"candidates": 2})
    r = CascadePlanner("cascade", CascadeVariant(), opts).plan(
        Problem("x", [Circle((0.0, 0.0), 0.2)], np.array([-0.7, -0.6]), np.array([0.6, 0.7])),
        Disk2D(0.03), np.random.default_rng(0),
    )  # fmt: skip
    assert r.trajectory.shape == (65, 2)
    with pytest.raises(InputError, match=r"started with level steps \(1, 4\)"):
        train_cascade(tiny_data, tmp_path / "s4", CascadeTrainConfig(**small), progress=False)


def test_local_features_train_from_a_run_without_them_and_plan(tiny_data, tmp_path):
    """``local_feat``: a run without local features is a valid ``init`` (widened), the
    trained cascade saves, loads (its local heads too) and plans the whole plan, and the run
    resumed without them is refused (its checkpoints hold other weights)."""
    small = dict(steps_per_level=3, batch_size=8, pool_problems=4, dims=(16, 32, 64))
    first = tmp_path / "plain"
    train_cascade(tiny_data, first, CascadeTrainConfig(**small), progress=False)
    cfg = CascadeTrainConfig(**small, local_feat=4, init=str(first))
    c = train_cascade(tiny_data, tmp_path / "local", cfg, progress=False)
    assert c.cfg.local_feat == 4 and all(m.cfg.local == 4 for m in c.models.values())
    opts = PlannerOptions(checkpoint=str(tmp_path / "local"), sampling={"candidates": 2})
    r = CascadePlanner("cascade", CascadeVariant(), opts).plan(
        Problem("x", [Circle((0.0, 0.0), 0.2)], np.array([-0.7, -0.6]), np.array([0.6, 0.7])),
        Disk2D(0.03), np.random.default_rng(0),
    )  # fmt: skip
    assert r.trajectory.shape == (65, 2)
    with pytest.raises(InputError, match="started with 4 local features"):
        train_cascade(tiny_data, tmp_path / "local", CascadeTrainConfig(**small), progress=False)


@pytest.mark.parametrize(
    "steps, why",
    [((1, 3), "does not fit"), ((2, 8), "lowest"), ((1, 8, 12), "multiple"),
     ((1, 64), "does not fit"), ((1, 4), "2 steps")],
)  # fmt: skip
def test_check_level_steps_names_the_rule_that_fails(steps, why):
    from cdmp.cascade.train import check_level_steps

    assert check_level_steps((1, 4, 16), 64, 3) == (1, 4, 16)
    with pytest.raises(ValueError, match=why):
        check_level_steps(steps, 64, 3 if why == "2 steps" else len(steps))


def test_save_load_gives_identical_samples(tmp_path):
    from cdmp.cascade.model import CascadeConfig, SamplingConfig

    c = Cascade(
        CascadeConfig(dims=(16, 32, 64), obs_dim=32), sampling=SamplingConfig(sample_steps=4)
    )
    c.save(tmp_path)
    d = Cascade.load(tmp_path)
    obs = torch.rand(1, 64, 64)
    s, g = torch.tensor([[-0.5, -0.5]]), torch.tensor([[0.5, 0.5]])
    a = c.plan_normalised(c.encode(obs), s, g, 3, torch.Generator().manual_seed(7))
    b = d.plan_normalised(d.encode(obs), s, g, 3, torch.Generator().manual_seed(7))
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert a.shape == (3, 65, 2)


def test_segments_and_windows():
    bad = np.zeros(65, bool)
    bad[[3, 4, 5, 30, 31, 33]] = True
    assert invalid_segments(bad) == [(3, 5), (30, 31), (33, 33)]
    wins = repair_windows(bad, 17)
    assert wins[0][0] == 0 and wins[0][1] - wins[0][0] + 1 >= 17
    # (30, 31) and (33, 33) widen into one window
    assert len(wins) == 2 and wins[1][0] <= 29 and wins[1][1] >= 34
    assert all(b - a + 1 >= 17 for a, b in wins)


def test_reference_variants_bend_but_keep_the_ends():
    ref = torch.stack([torch.linspace(-0.5, 0.5, 17), torch.zeros(17)], dim=1)
    v = reference_variants(ref, 7, 0.3)
    assert v.shape == (7, 17, 2)
    torch.testing.assert_close(v[0], ref)
    torch.testing.assert_close(v[:, 0], ref[0].expand(7, 2))
    torch.testing.assert_close(v[:, -1], ref[-1].expand(7, 2), atol=1e-6, rtol=0)
    heights = v[:, 8, 1]
    assert heights.abs().max() == pytest.approx(0.3, abs=1e-6)
    assert (heights > 0).sum() == 3 and (heights < 0).sum() == 3


def test_image_checker_is_close_to_truth():
    robot = Disk2D(0.03)
    p = Problem("x", [Circle((0.0, 0.0), 0.3)], np.array([-0.8, 0.0]), np.array([0.8, 0.0]))
    img = observe_image(p, robot.bounds)
    ic = ImageChecker.from_image(img, robot.bounds, 0.03, 0.0)
    q = np.random.default_rng(0).uniform(-1, 1, (4000, 2))
    truth = robot.bind(p.obstacles).states_valid(q)
    seen = ic.states_valid(q)
    assert np.mean(seen == truth) > 0.97
    assert np.mean(seen & ~truth) < 0.005  # rarely calls a colliding state free
    straight = np.linspace(p.start, p.goal, 65)
    assert violations(ic, straight).any()


@needs_bundle
def test_repair_fixes_one_colliding_segment_with_the_bundled_model():
    robot = Disk2D(0.03)
    # a disk that one lowest-level window (17 states, 0.4 long here) can bend around; one
    # wider than the window is the work of re-planning one level up (the test below)
    p = Problem("x", [Circle((0.0, 0.05), 0.12)], np.array([-0.8, 0.0]), np.array([0.8, 0.0]))
    c = Cascade.load(bundled_checkpoint("disk2d"))
    straight = np.linspace(p.start, p.goal, 65)
    truth = TruthChecker(robot, p)
    assert len(invalid_segments(violations(truth, straight))) == 1
    feats = c.encode(torch.as_tensor(observe_image(p, robot.bounds))[None])
    fixed, info = repair(
        c, straight, truth, feats[1], torch.Generator().manual_seed(0), samples=8, rounds=2
    )
    assert info["rounds"] >= 1
    assert score_trajectory(robot, p, fixed).success


@needs_bundle
def test_replan_takes_the_way_around_a_wall_and_keeps_the_rest():
    from cdmp.cascade.repair import replan
    from cdmp.types import Box2D

    robot = Disk2D(0.03)
    # a wall across the straight line, longer than a lowest-level window can bend around
    p = Problem("x", [Box2D((0.0, 0.0), (0.1, 0.9))], np.array([-0.8, 0.0]), np.array([0.8, 0.0]))
    c = Cascade.load(bundled_checkpoint("disk2d"))
    img = observe_image(p, robot.bounds)
    seen = ImageChecker.from_image(img, robot.bounds, 0.03, 0.01)
    feats = c.encode(torch.as_tensor(img)[None])
    straight = np.linspace(p.start, p.goal, 65)
    bad = violations(seen, straight)
    width = 49
    ((a, b),) = repair_windows(bad, width)
    out, info = replan(c, straight, seen, feats, torch.Generator().manual_seed(0), width, 4, 64)
    assert info == {"replanned": 1, "replaced": 1}
    assert out.shape == straight.shape
    np.testing.assert_array_equal(out[: a + 1], straight[: a + 1])  # outside the window: kept
    np.testing.assert_array_equal(out[b:], straight[b:])
    assert not violations(seen, out).any()
    assert score_trajectory(robot, p, out).success  # against the true obstacles


def test_seeded_fallback_replans_only_the_invalid_run():
    from cdmp.cascade.planner import seeded_fallback
    from cdmp.experts.ompl_planner import seed_ompl

    seed_ompl(0)
    robot = Disk2D(0.03)
    p = Problem("x", [Circle((0.0, 0.0), 0.2)], np.array([-0.8, 0.0]), np.array([0.8, 0.0]))
    img = observe_image(p, robot.bounds)
    seen = ImageChecker.from_image(img, robot.bounds, 0.03, 0.01)
    straight = np.linspace(p.start, p.goal, 65)
    bad = violations(seen, straight)
    assert bad.any()
    out, how = seeded_fallback(straight, seen, robot, time_limit=1.0)
    assert how == "segments"
    # the run's re-plan spliced in with at least as many states as it had
    assert out.shape[1] == 2 and len(out) >= len(straight)
    # the states that were valid (up to the run's anchors) are kept as they were
    a = int(np.argmax(bad)) - 1
    b = len(bad) - int(np.argmax(bad[::-1]))
    np.testing.assert_array_equal(out[: a + 1], straight[: a + 1])
    np.testing.assert_array_equal(out[len(out) - (len(straight) - b) :], straight[b:])
    assert not violations(seen, out).any()
    assert score_trajectory(robot, p, out).success  # against the true obstacles


def test_seeded_fallback_grows_its_trees_with_the_robots_own_range(expert_configs):
    """The fallback's RRT-Connect takes the robot's longest edge, as the rrt-connect
    baseline does (the Panda's 0.5 rad; OMPL's default made 2.7x fewer plans a second)."""
    from cdmp.cascade.planner import seeded_fallback

    robot = Disk2D(0.03)
    robot.planner_range = 0.25
    p = Problem("x", [Circle((0.0, 0.0), 0.2)], np.array([-0.8, 0.0]), np.array([0.8, 0.0]))
    seeded_fallback(np.linspace(p.start, p.goal, 65), TruthChecker(robot, p), robot, 1.0)
    assert expert_configs and {c.range for c in expert_configs} == {0.25}


@pytest.mark.parametrize("planner", ["lbkpiece", "ompl:BKPIECE1"])
def test_seeded_fallback_replans_with_the_planner_it_is_given(expert_configs, planner):
    """The local re-plans go to the named OMPL planner (the bundled Panda checkpoint's
    LBKPIECE1), and its plan passes the check it was made against and the truth."""
    from cdmp.cascade.planner import seeded_fallback
    from cdmp.experts.ompl_planner import seed_ompl

    seed_ompl(0)
    robot = Disk2D(0.03)
    p = Problem("x", [Circle((0.0, 0.0), 0.2)], np.array([-0.8, 0.0]), np.array([0.8, 0.0]))
    seen = ImageChecker.from_image(observe_image(p, robot.bounds), robot.bounds, 0.03, 0.01)
    out, how = seeded_fallback(np.linspace(p.start, p.goal, 65), seen, robot, 2.0,
                               planner=planner)  # fmt: skip
    assert how in ("segments", "whole") and {c.planner for c in expert_configs} == {planner}
    assert not violations(seen, out).any()
    assert score_trajectory(robot, p, out).success


def test_sampling_refuses_a_fallback_planner_ompl_does_not_name():
    from cdmp.cascade.model import SamplingConfig

    assert SamplingConfig(fallback_planner="lbkpiece").fallback_planner == "lbkpiece"
    assert SamplingConfig(fallback_planner="ompl:BKPIECE1").fallback_planner == "ompl:BKPIECE1"
    # a name OMPL has no planner class for, and a class of OMPL's that is no planner
    for name in ("rrt-konnect", "ompl:RRTKonnect", "ompl:PathSimplifier", "ompl:"):
        with pytest.raises(ValueError, match="fallback_planner"):
            SamplingConfig(fallback_planner=name)


def test_seeded_fallback_reports_failure_when_the_goal_is_walled_in():
    from cdmp.cascade.planner import seeded_fallback
    from cdmp.types import Box2D

    robot = Disk2D(0.03)
    # the goal sits inside a closed square of walls: nothing can reach it
    walls = [
        Box2D((0.3, 0.3), (0.04, 0.54)),
        Box2D((0.7, 0.3), (0.04, 0.54)),
        Box2D((0.5, 0.55), (0.44, 0.04)),
        Box2D((0.5, 0.05), (0.44, 0.04)),
    ]
    p = Problem("x", walls, np.array([-0.8, 0.0]), np.array([0.5, 0.3]))
    truth = TruthChecker(robot, p)
    straight = np.linspace(p.start, p.goal, 65)
    out, how = seeded_fallback(straight, truth, robot, time_limit=0.2)
    assert how == "failed"
    np.testing.assert_array_equal(out, straight)


@pytest.mark.parametrize("levels", [2, 3])
def test_panda_cascade_trains_and_plans_on_point_clouds(panda_tiny_data, tmp_path_factory, levels):
    from cdmp.scenes import make_domain

    data = panda_tiny_data
    cfg = CascadeTrainConfig(
        levels=levels,
        steps_per_level=4,
        batch_size=8,
        pool_problems=4,
        dims=(16, 32, 64),
        scene_points=64,
        robot_points=32,
    )
    run = tmp_path_factory.mktemp("run")
    c = train_cascade(data, run, cfg, progress=False)
    assert c.cfg.obs == "points" and c.cfg.T == 48
    d = make_domain("panda-tabletop")
    robot = d.robot()
    p = d.sample(5, 0)
    opts = PlannerOptions(checkpoint=str(run), sampling={"candidates": 2, "top_candidates": 4})
    planner = CascadePlanner("cascade", CascadeVariant(), opts)
    r = planner.plan(p, robot, np.random.default_rng(0))
    assert r.trajectory.shape == (49, 7)
    np.testing.assert_allclose(r.trajectory[0], p.start)
    np.testing.assert_allclose(r.trajectory[-1], p.goal)
    assert robot.within_limits(r.trajectory).all()
    if levels == 2:  # the true geometry's guide is made for 2D states: refused, with why
        gt = CascadePlanner("cascade-gt", CascadeVariant(guidance="gt"), opts)
        with pytest.raises(ValueError, match="7 dimensions"):
            gt.prepare(robot)


def test_seven_dimensional_references_bend_square_to_their_chord_both_ways():
    g = torch.Generator().manual_seed(0)
    ref = torch.linspace(0, 1, 17)[:, None] * torch.linspace(-0.5, 0.5, 7)[None]
    v = reference_variants(ref, 7, 0.3, g)
    assert v.shape == (7, 17, 7)
    torch.testing.assert_close(v[0], ref)
    torch.testing.assert_close(v[:, 0], ref[0].expand(7, 7))
    torch.testing.assert_close(v[:, -1], ref[-1].expand(7, 7), atol=1e-6, rtol=0)
    off = v[1:, 8] - ref[8]  # (6, 7) the bends at mid-window
    chord = (ref[-1] - ref[0]) / (ref[-1] - ref[0]).norm()
    torch.testing.assert_close(off @ chord, torch.zeros(6), atol=1e-5, rtol=0)
    torch.testing.assert_close(off[0::2], -off[1::2])  # each direction both ways
    torch.testing.assert_close(off[0::2].norm(dim=1), torch.tensor([0.1, 0.2, 0.3]))
    dirs = off[0::2] / off[0::2].norm(dim=1, keepdim=True)
    assert (dirs @ dirs.T - torch.eye(3)).abs().max() < 0.99  # three different directions


def test_the_truth_check_searches_with_the_robots_own_search_check():
    """``--collision-check truth`` plans as the rrt-connect baseline does: a tree search with
    the robot's sampled motions (the Panda certifies them, several times dearer), the path
    certified after; its scalar functions are the robot's own."""
    from cdmp.robots.panda.robot import Panda
    from cdmp.scenes import make_domain

    robot = Panda()
    p = make_domain("panda-tabletop").sample(3, 0)
    truth = TruthChecker(robot, p)
    search = truth.for_search()
    assert not truth.sampled and search.sampled
    g = np.random.default_rng(0)
    qa = np.clip(p.start + g.normal(0, 0.3, (40, 7)), robot.lower, robot.upper)
    qb = np.clip(qa + g.normal(0, 0.2, qa.shape), robot.lower, robot.upper)
    own = robot.bind(p.obstacles)
    np.testing.assert_array_equal(search.motions_valid(qa, qb),
                                  own.for_search().motions_valid(qa, qb))  # fmt: skip
    np.testing.assert_array_equal(truth.motions_valid(qa, qb), own.motions_valid(qa, qb))
    fn = search.motion_fn()
    assert [fn(a, b) for a, b in zip(qa, qb)] == list(search.motions_valid(qa, qb))
    disk = TruthChecker(Disk2D(0.03), Problem("d", [], np.zeros(2), np.ones(2) * 0.5))
    assert disk.for_search().motions_valid(np.zeros((1, 2)), np.full((1, 2), 0.5))[0]


@needs_bundle
def test_unguided_variant_leaves_out_the_observed_guide(monkeypatch):
    """Table III's unguided column: the bundled image sampling guides half of the top
    level's candidates away from the observed obstacles; ``guidance="none"`` draws with no
    guide at all, the default variant with the observed one."""
    import cdmp.cascade.planner as cp
    from cdmp.scenes.nav2d import make_problem_set

    calls = []
    real = cp.observed_guide

    def spy(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(cp, "observed_guide", spy)
    ps = make_problem_set(1, seed=9)
    robot = Disk2D(ps.robot_params["radius"])
    for variant, expect in ((CascadeVariant(guidance="none"), 0), (CascadeVariant(), 1)):
        calls.clear()
        planner = CascadePlanner("c", variant, PlannerOptions())
        planner.plan(ps.problems[0], robot, np.random.default_rng(0))
        assert len(calls) == expect


def test_references_bend_the_way_their_states_gain_clearance_first():
    """With ``away``, the first half of the bends follow it (each state by its share of the
    largest, the highest bend as tall as ``scale``), the rest bend as without it; a zero
    ``away`` changes nothing."""
    g = torch.Generator().manual_seed(0)
    ref = torch.linspace(0, 1, 17)[:, None] * torch.linspace(-0.5, 0.5, 7)[None]
    away = torch.zeros(17, 7)
    away[:, 2] = 1.0
    v = reference_variants(ref, 8, 0.4, g, away)
    assert v.shape == (8, 17, 7)
    torch.testing.assert_close(v[0], ref)
    torch.testing.assert_close(v[:, [0, -1]], ref[[0, -1]].expand(8, 2, 7), atol=1e-6, rtol=0)
    off = v[1:5, 8] - ref[8]  # the four along away, at mid-window
    torch.testing.assert_close(off[:, 2], torch.tensor([0.1, 0.2, 0.3, 0.4]))
    torch.testing.assert_close(off[:, [0, 1, 3, 4, 5, 6]], torch.zeros(4, 6))
    rest = v[5:, 8] - ref[8]
    chord = (ref[-1] - ref[0]) / (ref[-1] - ref[0]).norm()
    torch.testing.assert_close(rest @ chord, torch.zeros(3), atol=1e-5, rtol=0)
    plain = reference_variants(ref, 8, 0.4, torch.Generator().manual_seed(0))
    zero = reference_variants(ref, 8, 0.4, torch.Generator().manual_seed(0), torch.zeros(17, 7))
    torch.testing.assert_close(zero, plain)
