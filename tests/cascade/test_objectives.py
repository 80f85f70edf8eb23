"""The cascade's training objectives: the collision hinge against the expert's own plan, and
the rows drawn by their detour."""

import numpy as np
import pytest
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


def test_detour_ratios_against_hand_worked_plans():
    """A straight plan is 1; an L of two equal legs is sqrt(2); a plan that comes back to
    its start, and one that winds more than the cap, weigh as the cap."""
    from cdmp.cascade.objectives import DETOUR_CAP, detour_ratios

    line = np.linspace([0.0, 0.0], [1.0, 0.0], 9)
    ell = np.concatenate([np.linspace([0, 0], [1, 0], 5), np.linspace([1, 0], [1, 1], 5)[1:]])
    loop = np.concatenate([np.linspace([0, 0], [1, 0], 5), np.linspace([1, 0], [0, 0], 5)[1:]])
    zigzag = np.array([[0, 0], [0, 5], [0.5, 0], [0.5, 5], [1, 0], [1, 0], [1, 0], [1, 0],
                       [1, 0]], dtype=float)  # fmt: skip
    got = detour_ratios(np.stack([line, ell, loop, zigzag]))
    assert np.allclose(got, [1.0, np.sqrt(2.0), DETOUR_CAP, DETOUR_CAP])


@pytest.fixture(scope="module")
def nav2d_tiny_data(tmp_path_factory):
    """48 expert plans of the 2D benchmark (some straight, some around obstacles)."""
    from cdmp.data.generate import GenerateConfig, generate

    d = tmp_path_factory.mktemp("nav2d-detour")
    generate(GenerateConfig(num=48, seed=5, shard_size=48), d, workers=1)
    return d


def test_rows_are_drawn_in_proportion_to_their_detour(nav2d_tiny_data):
    """With ``detour_power`` the rows a batch draws follow the weights (ratio ** power,
    normalised): their frequencies over many draws match them, where the weights are far
    from uniform; with power 0 the draws are the uniform stream of before."""
    from cdmp.cascade.objectives import TopObjective, detour_ratios, detour_weights

    data, cfg = _data(nav2d_tiny_data)
    ratios = detour_ratios(data.denorm(data.traj).numpy())
    p = detour_weights(ratios, 4.0)
    assert p is not None and np.isclose(p.sum(), 1.0)
    assert np.allclose(p, ratios**4 / (ratios**4).sum())
    assert p.max() > 3 * p.min()  # far from uniform, so a uniform draw would fail below
    obj = TopObjective(cfg, data, LossConfig(detour_power=4.0))
    n = 40_000
    rows, _ = obj._rows(np.random.default_rng(1), n * obj.loss_cfg.per_obs)
    freq = np.bincount(rows, minlength=len(data)) / n
    sd = np.sqrt(p * (1 - p) / n)
    assert np.all(np.abs(freq - p) < 5 * sd + 1e-12)
    plain = TopObjective(cfg, data, LossConfig())
    got, _ = plain._rows(np.random.default_rng(1), 4 * plain.loss_cfg.per_obs)
    assert np.array_equal(got, np.random.default_rng(1).integers(0, len(data), 4))
    with pytest.raises(ValueError, match="detour_power"):
        TopObjective(cfg, data, LossConfig(detour_power=-1.0))


def test_the_datasets_detours_taken_a_chunk_at_a_time_are_the_whole_sets(nav2d_tiny_data):
    from cdmp.cascade.objectives import _data_detours, detour_ratios

    data, _ = _data(nav2d_tiny_data)
    whole = detour_ratios(data.denorm(data.traj).numpy())
    assert np.array_equal(_data_detours(data, chunk=5), whole)  # 48 plans: 10 chunks
    assert np.array_equal(_data_detours(data), whole)
