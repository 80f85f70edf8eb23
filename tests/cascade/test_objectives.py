"""The cascade's training objectives: the collision hinge against the expert's own plan."""

import numpy as np
import torch

from cdmp.cascade.objectives import LossConfig, LowerObjective, collision_hinge
from cdmp.cascade.train import CascadeTrainConfig, cascade_config_for
from cdmp.data.dataset import ExpertDataset
from cdmp.learned.data import TrainingData


def _data(path):
    ds = ExpertDataset(path)
    cfg = cascade_config_for(ds, CascadeTrainConfig(scene_points=64, robot_points=32))
    return TrainingData(ds, cfg), cfg


def test_the_relative_hinge_leaves_the_experts_own_plan_alone(panda_tiny_data):
    """Expert Panda plans run closer than the loss's spheres and margin allow (the base's
    spheres reach into the floor, the hand near the table): the plain hinge charges them and
    pushes them off; relative to the expert it costs nothing and has no gradient there, and
    a plan moved off the expert's is charged for what it loses where the expert was close."""
    data, _ = _data(panda_tiny_data)
    rows = torch.arange(len(data))
    x0 = data.traj.clone()
    plain = collision_hinge(x0, data, rows, 0.0, 0.05)
    assert (plain > 0).all()  # the expert's plans, charged by the plain hinge
    x = x0.clone().requires_grad_(True)
    rel = collision_hinge(x, data, rows, 0.0, 0.05, x0)
    rel.sum().backward()
    assert float(rel.detach().abs().max()) == 0.0 and float(x.grad.abs().max()) == 0.0
    # the same plans lowered towards the table (joint 2 bends the shoulder down)
    moved = x0.clone()
    moved[..., 1] += 0.15
    got = collision_hinge(moved, data, rows, 0.0, 0.05, x0)
    want = collision_hinge(moved, data, rows, 0.0, 0.05)
    assert (got <= want + 1e-6).all() and (got > 0).any()


def test_a_lower_objective_batch_with_the_relative_hinge_trains(panda_tiny_data):
    """One loss evaluation of the lowest level, plain and relative: both finite, and the
    relative one's collision term no larger on the same batch."""
    from cdmp.models.denoiser import Denoiser

    data, cfg = _data(panda_tiny_data)
    model = Denoiser(cfg.denoiser_config(1))
    out = []
    for relative in (False, True):
        obj = LowerObjective(cfg, data, 1, LossConfig(collision_t_frac=1.0,
                                                      collision_relative=relative))  # fmt: skip
        batch = obj.batch(np.random.default_rng(0), 8)
        loss, parts = obj.loss(model, batch, torch.Generator().manual_seed(0))
        assert torch.isfinite(loss)
        out.append(parts["collision"])
    assert out[1] <= out[0] + 1e-9
