"""The numba collision cost of refinement against its torch reference (autograd)."""

import numpy as np
import pytest
import torch

from cdmp.cascade.refine import REACH, DistanceField, RefineConfig, _panda_cost, refine


@pytest.fixture(scope="module")
def panda():
    from cdmp.robots import make_robot

    return make_robot("panda")


def _field(rng, signed):
    shelf = rng.uniform([0.3, -0.5, 0.0], [0.8, 0.5, 0.02], (3000, 3))
    wall = rng.uniform([0.45, -0.5, 0.0], [0.55, 0.5, 0.6], (4000, 3))
    return DistanceField.from_points(np.concatenate([shelf, wall]), within=REACH, signed=signed)


@pytest.mark.parametrize("signed", [False, True])
def test_arm_cost_matches_torch(panda, signed):
    rng = np.random.default_rng(3)
    field = _field(rng, signed)
    lo, hi = np.asarray(panda.lower), np.asarray(panda.upper)
    q = rng.uniform(lo, hi, (3, 40, 7))
    q[0, :5] = [0.0, 0.3, 0.0, -1.5, 0.0, 1.8, 0.8]  # near the wall: costs and gradients
    qt = torch.as_tensor(q, dtype=torch.float64)
    ref_cost, ref_reach = _panda_cost(field, panda, 0.05, fast=False)
    fast_cost, fast_reach = _panda_cost(field, panda, 0.05, fast=True)
    torch.testing.assert_close(fast_reach, ref_reach)
    a = qt.clone().float().requires_grad_(True)
    ca, cla = ref_cost(a)
    ca.sum().backward()
    b = qt.clone().requires_grad_(True)
    cb, clb = fast_cost(b)
    cb.sum().backward()
    assert (cla < 0.05).any() and (cla >= 0.05).any()  # both sides of the hinge are exercised
    np.testing.assert_allclose(clb.numpy(), cla.numpy(), atol=2e-4)
    np.testing.assert_allclose(cb.detach().numpy(), ca.detach().numpy(), rtol=1e-3, atol=1e-5)
    scale = float(a.grad.abs().max())
    np.testing.assert_allclose(b.grad.numpy(), a.grad.numpy(), atol=2e-3 * scale)


def test_self_pairs_match_torch(panda):
    """Random configurations, no obstacle: what is charged is the watched self pairs that
    come within the kept gap."""
    rng = np.random.default_rng(4)
    field = DistanceField(torch.full((2, 2, 2), 1e3), np.zeros(3), 1e3)
    q = np.asarray(panda.lower) + (np.asarray(panda.upper) - np.asarray(panda.lower)) * (
        rng.uniform(0, 1, (1, 400, 7)))  # fmt: skip
    ref_cost, _ = _panda_cost(field, panda, 0.0, fast=False)
    fast_cost, _ = _panda_cost(field, panda, 0.0, fast=True)
    a = torch.tensor(q, dtype=torch.float32, requires_grad=True)
    b = torch.tensor(q, dtype=torch.float64, requires_grad=True)
    ca, _ = ref_cost(a)
    cb, _ = fast_cost(b)
    assert float(ca.detach()) > 0  # some pair is charged
    ca.backward()
    cb.backward()
    np.testing.assert_allclose(float(cb.detach()), float(ca.detach()), rtol=1e-3)
    np.testing.assert_allclose(b.grad.numpy(), a.grad.numpy(), atol=2e-3 * float(a.grad.abs().max()))


def test_refine_fast_matches_torch(panda):
    """Whole refinements agree (float32 against float64 arithmetic: close, not equal)."""
    rng = np.random.default_rng(5)
    field = _field(rng, True)
    a = np.array([0.0, 0.3, 0.0, -1.5, 0.0, 1.8, 0.8])
    b = np.array([0.9, 0.5, 0.2, -1.2, 0.1, 1.7, 0.6])
    tr = (a + np.linspace(0, 1, 12)[:, None] * (b - a))[None]
    slow = refine(tr, field, panda, RefineConfig(iterations=10, fast=False))
    fast = refine(tr, field, panda, RefineConfig(iterations=10, fast=True))
    assert np.abs(slow - tr).max() > 1e-3  # it moved
    np.testing.assert_allclose(fast, slow, atol=1e-3)
