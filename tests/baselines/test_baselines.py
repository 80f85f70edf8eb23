import argparse

import numpy as np
import pytest
import torch

from cdmp.baselines.chomp import CHOMPPlanner
from cdmp.baselines.train import train_baseline
from cdmp.cascade.guidance import collision_guide
from cdmp.cascade.model import Cascade, CascadeConfig, SamplingConfig
from cdmp.data.generate import GenerateConfig, generate
from cdmp.geometry import Scene2D, sdf
from cdmp.learned.observe import observe_image
from cdmp.planners import PlannerOptions, make_planner
from cdmp.robots import Disk2D
from cdmp.types import Box2D, Circle, Problem

pytestmark = pytest.mark.ompl

PROBLEM = Problem("x", [Circle((0.0, 0.0), 0.25)], np.array([-0.7, -0.1]), np.array([0.7, 0.1]))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("bl")
    generate(GenerateConfig(num=80, seed=4, shard_size=80), d / "data", workers=1)
    out = {}
    for method in ("diffuser", "hdiffuser", "mpinets"):
        a = argparse.Namespace(
            method=method,
            data=str(d / "data"),
            out=str(d / method),
            steps=30,
            batch_size=16,
            lr=1e-3,
            seed=0,
            limit=None,
            snapshot_every=0,
            device=None,
            reuse_top=None,
        )
        assert train_baseline(a) == 0
        out[method] = str(d / method)
    return out


@pytest.mark.parametrize(
    "name,family",
    [
        ("diffuser", "diffuser"),
        ("hdiffuser", "hdiffuser"),
        ("edmp", "diffuser"),
        ("mpinets", "mpinets"),
    ],
)
def test_each_learned_baseline_plans_through_the_protocol(runs, name, family):
    planner = make_planner(
        name,
        PlannerOptions(
            checkpoint=f"{family}={runs[family]}", sampling={"candidates": 3, "sample_steps": 3}
        ),
    )
    r = planner.plan(PROBLEM, Disk2D(0.03), np.random.default_rng(0))
    t = r.trajectory
    assert t.ndim == 2 and t.shape[1] == 2 and np.isfinite(t).all()
    np.testing.assert_allclose(t[0], PROBLEM.start)
    if name != "mpinets":  # a policy rollout ends where it stops; diffusion plans inpaint
        assert t.shape == (65, 2)
        np.testing.assert_allclose(t[-1], PROBLEM.goal)


def test_chomp_lowers_its_cost_and_clears_a_known_obstacle():
    robot = Disk2D(0.03)
    p = Problem("c", [Circle((0.0, 0.02), 0.2)], np.array([-0.8, 0.0]), np.array([0.8, 0.0]))
    planner = CHOMPPlanner()
    traj, hist = planner.optimize(p.obstacles, p.start, p.goal, 0.03)
    assert hist[-1] < 0.5 * hist[0]
    assert robot.bind(p.obstacles).states_valid(traj).all()
    r = planner.plan(p, robot, None)
    assert r.trajectory.shape == (65, 2)


def test_chomp_says_it_plans_for_the_disk_only():
    from cdmp.robots.panda.robot import Panda

    p = Problem("c", [], np.zeros(7), np.full(7, 0.1))
    with pytest.raises(ValueError, match=r"disk2d\) only, not 'panda'"):
        CHOMPPlanner().plan(p, Panda(), None)


def test_guided_sampling_moves_samples_away_from_an_obstacle():
    torch.manual_seed(0)
    c = Cascade(
        CascadeConfig(steps=(1,), dims=(16, 32, 64), obs_dim=32),
        sampling=SamplingConfig(sample_steps=8),
    )
    p = Problem("g", [Box2D((0.0, 0.0), (0.3, 0.8))], np.array([-0.7, 0.0]), np.array([0.7, 0.0]))
    feats = c.encode(torch.as_tensor(observe_image(p, np.array([[-1, -1], [1, 1]])))[None])
    s, g = torch.tensor([[-0.7, 0.0]]), torch.tensor([[0.7, 0.0]])
    plain = c.sample_top(feats, s, g, 8, torch.Generator().manual_seed(3))
    guide = collision_guide(p, c, 0.03, clearance=0.05, weight=0.05, iters=3)
    guided = c.sample_top(feats, s, g, 8, torch.Generator().manual_seed(3), guide=guide)
    scene = Scene2D.from_obstacles(p.obstacles)

    def depth(x):  # how far inside the obstacle the states go, summed
        d = sdf(scene, c.denorm(x).numpy().reshape(-1, 2))
        return float(np.clip(0.03 - d, 0, None).sum())

    assert depth(guided) < 0.5 * depth(plain)


def test_mpinets_trains_and_rolls_out_on_panda_point_clouds(panda_tiny_data, tmp_path):
    from cdmp.baselines.mpinets import MPiNetsPlanner, train_mpinets
    from cdmp.planners import PlannerOptions
    from cdmp.scenes import make_domain

    m = train_mpinets(panda_tiny_data, tmp_path, 3, 8, 1e-3, 0, progress=False, points=(64, 32))
    assert m.cfg.obs == "points" and m.cfg.state_dim == 7
    d = make_domain("panda-tabletop")
    p = d.sample(5, 0)
    r = MPiNetsPlanner(PlannerOptions(checkpoint=str(tmp_path))).plan(
        p, d.robot(), np.random.default_rng(0)
    )
    assert r.trajectory.shape[1] == 7 and len(r.trajectory) >= 2
    np.testing.assert_allclose(r.trajectory[0], p.start)
