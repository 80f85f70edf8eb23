"""MπNets as published: the robot observed where it is, every expert state trained on (the
last one's target is itself), the point-match loss on the robot's surface points."""

import json

import numpy as np
import pytest
import torch

from cdmp.baselines.mpinets import (
    MPiNetsConfig,
    MPiNetsObjective,
    MPiNetsPlanner,
    MPiNetsPolicy,
    disk_images,
    load_mpinets,
    policy_clouds,
    policy_images,
    save_mpinets,
)
from cdmp.geometry import Scene2D, render_occupancy
from cdmp.learned.observe import OBSTACLE, ROBOT, TARGET
from cdmp.planners import PlannerOptions
from cdmp.robots import Disk2D
from cdmp.types import Circle, Problem

BOUNDS = np.array([[-1.0, -1.0], [1.0, 1.0]])


def test_the_disk_is_drawn_as_an_obstacle_of_its_size_would_be():
    centres = np.array([[0.1, -0.3], [-0.77, 0.52]])
    got = disk_images(torch.tensor(centres, dtype=torch.float64), 0.03, (-1, -1), (1, 1), 64)
    for c, img in zip(centres, got.numpy()):
        want = render_occupancy(Scene2D.from_obstacles([Circle(tuple(c), 0.03)]), BOUNDS, 64)
        np.testing.assert_allclose(img, want, atol=1e-5)


def test_the_panda_loss_points_follow_the_links_as_the_reference_kinematics_moves_them():
    from cdmp.robots.panda.kinematics import chain, fk_numpy
    from cdmp.robots.panda.surface import SurfacePoints, moving_links

    sp = SurfacePoints(256)
    q = np.random.default_rng(0).uniform(-1.5, 1.5, (3, 7))
    got = sp(torch.tensor(q)).numpy()
    f = fk_numpy(q)[:, sp.link.numpy()]  # (3, 256, 4, 4)
    want = np.einsum("bnij,nj->bni", f[..., :3, :3], sp.xyz.numpy()) + f[..., :3, 3]
    np.testing.assert_allclose(got, want, atol=1e-9)
    moving = moving_links(chain())
    assert not moving[0] and moving[1:].all()  # the base alone stays
    assert moving[sp.link.numpy()].all()


def _data(n=6, t=9, seed=0):
    """A stand-in for TrainingData on 2D: straight plans, no obstacles."""
    rng = np.random.default_rng(seed)
    a, b = rng.uniform(-0.8, 0.8, (2, n, 2))
    s = np.linspace(0, 1, t)[None, :, None]

    class D:
        traj = torch.tensor(a[:, None] + s * (b - a)[:, None], dtype=torch.float32)

        def __len__(self):
            return n

        def denorm(self, x):
            return x

        def image(self, idx):
            return torch.zeros(len(idx), 64, 64)

        def hinge(self, x, rows, radius, margin):
            return torch.zeros(len(x))

    return D()


def test_every_expert_state_is_trained_on_and_the_last_ones_target_is_itself():
    cfg = MPiNetsConfig(input_noise=0.0)
    data = _data()
    b = MPiNetsObjective(cfg, data).batch(np.random.default_rng(1), 512)
    traj = data.traj.reshape(-1, 2)
    at_goal = (b["q"] == b["goal"]).all(1)
    assert at_goal.any() and (b["next"][at_goal] == b["goal"][at_goal]).all()
    starts = (b["q"][:, None] == data.traj[:, 0][None]).all(-1).any(1)
    assert starts.any()
    # each next state is the one after q on its plan (or q itself at the end)
    for q, nxt in zip(b["q"], b["next"]):
        i = int(((traj - q).abs().sum(1) == 0).nonzero()[0])
        j = i if (i + 1) % data.traj.shape[1] == 0 else i + 1
        assert torch.equal(traj[j], nxt)


def test_the_training_observation_shows_the_disk_where_the_perturbed_input_puts_it():
    cfg = MPiNetsConfig(input_noise=0.05)
    b = MPiNetsObjective(cfg, _data()).batch(np.random.default_rng(2), 32)
    assert b["obs"].shape == (32, 3, 64, 64)
    want = policy_images(torch.zeros(32, 64, 64), b["q"], b["goal"], cfg)
    torch.testing.assert_close(b["obs"], want)
    assert not torch.equal(b["q"], _nearest_expert(b["q"]))  # it was perturbed


def _nearest_expert(q):
    traj = _data().traj.reshape(-1, 2)
    return traj[torch.cdist(q, traj).argmin(1)]


def test_a_cloud_holds_the_robot_at_q_the_obstacles_and_the_target_at_the_goal():
    from cdmp.robots.panda.collision import PandaModel

    cfg = MPiNetsConfig(state_dim=7, obs="points", n_robot_points=64, n_target_points=16)
    rng = np.random.default_rng(0)
    q, goal = np.zeros((1, 7)), np.full((1, 7), 0.5)
    scene = rng.uniform(-1, 1, (1, 30, 3))
    c = policy_clouds(scene, q, goal, cfg, rng).numpy()[0]
    assert c.shape == (64 + 30 + 16, 4)
    np.testing.assert_array_equal(c[:64, 3], ROBOT)
    np.testing.assert_array_equal(c[64:94, 3], OBSTACLE)
    np.testing.assert_array_equal(c[94:, 3], TARGET)
    np.testing.assert_allclose(c[64:94, :3], scene[0], atol=1e-6)
    m = PandaModel()
    for rows, at in ((c[:64, :3], q[0]), (c[94:, :3], goal[0])):
        w = m.centres_np(at[None])[0]  # every point lies inside some sphere of the arm there
        d = np.linalg.norm(rows[:, None] - w[None, :, :3], axis=-1) - m.s_local[None, :, 3]
        assert d.min(axis=1).max() < 0.02


def test_the_rollout_re_observes_the_robot_where_it_is(monkeypatch, tmp_path):
    torch.manual_seed(0)
    m = MPiNetsPolicy(MPiNetsConfig(max_steps=5))
    save_mpinets(tmp_path, m)
    seen = []
    real = MPiNetsPolicy.encode_obs

    def spy(self, obs):
        seen.append(obs.clone())
        return real(self, obs)

    monkeypatch.setattr(MPiNetsPolicy, "encode_obs", spy)
    p = Problem("r", [Circle((0.0, 0.0), 0.2)], np.array([-0.7, -0.1]), np.array([0.7, 0.1]))
    r = MPiNetsPlanner(PlannerOptions(checkpoint=str(tmp_path))).plan(
        p, Disk2D(0.03), np.random.default_rng(0)
    )
    assert len(seen) == len(r.trajectory) - 1 == 5
    cfg = m.cfg
    for obs, x in zip(seen, r.trajectory):
        here = disk_images(torch.tensor(x[None], dtype=torch.float32), 0.03, cfg.lower,
                           cfg.upper, 64)  # fmt: skip
        torch.testing.assert_close(obs[0, 1], here[0])


def test_a_checkpoint_of_the_old_format_is_refused_with_a_reason(tmp_path):
    from cdmp.io import InputError

    save_mpinets(tmp_path, MPiNetsPolicy(MPiNetsConfig()))
    f = tmp_path / "mpinets.json"
    meta = json.loads(f.read_text())
    meta["format"] = "cdmp.mpinets/v1"
    f.write_text(json.dumps(meta))
    with pytest.raises(InputError, match="saw the robot only where it started"):
        load_mpinets(tmp_path)
