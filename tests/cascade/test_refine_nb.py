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


@pytest.mark.parametrize("n", [1, 31, 64, 389])
def test_the_threads_give_the_one_thread_figures_to_the_bit(panda, n):
    """The parallel kernel (configurations shared out by thread) against the serial one,
    for fewer configurations than a thread takes and for uneven shares."""
    from cdmp.cascade.refine import _self_pairs
    from cdmp.cascade.refine_nb import ArmCost

    rng = np.random.default_rng(n)
    field = _field(rng, True)
    lo, hi = np.asarray(panda.lower), np.asarray(panda.upper)
    q = rng.uniform(lo, hi, (n, 7))
    near = max(1, n // 2)  # half of them near the wall
    q[:near] = 0.5 * q[:near] + 0.5 * np.array([0.0, 0.3, 0.0, -1.5, 0.0, 1.8, 0.8])
    one = ArmCost(field, panda, 0.05, _self_pairs(panda), parallel=False).numpy(q, 0.005)
    many = ArmCost(field, panda, 0.05, _self_pairs(panda), parallel=True).numpy(q, 0.005)
    assert (one[0] > 0).any()  # some configuration is charged
    for a, b in zip(one, many):
        np.testing.assert_array_equal(a, b)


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
    scale = float(a.grad.abs().max())
    np.testing.assert_allclose(b.grad.numpy(), a.grad.numpy(), atol=2e-3 * scale)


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


@pytest.mark.parametrize("between, step_out, respace", [(1, False, False), (2, True, True)])
def test_the_numba_loop_takes_the_torch_loops_steps(panda, between, step_out, respace):
    """Three candidates (two bent), the loop's options on and off: the numba loop's iterates
    are the torch loop's (float64 against float32), the ``done`` test is asked at the same
    steps and the same plans, and the clock's ``stop`` ends both alike."""
    rng = np.random.default_rng(6)
    field = _field(rng, True)
    a = np.array([0.0, 0.3, 0.0, -1.5, 0.0, 1.8, 0.8])
    b = np.array([0.9, 0.5, 0.2, -1.2, 0.1, 1.7, 0.6])
    tr = (a + np.linspace(0, 1, 25)[:, None] * (b - a))[None].repeat(3, 0)
    tr[1:, 1:-1] += rng.normal(0, 0.05, tr[1:, 1:-1].shape)
    cfg = dict(iterations=15, between=between, step_out=step_out, respace=respace,
               check_every=4)  # fmt: skip
    asked = {True: [], False: []}
    out = {}
    for fast in (False, True):

        def done(now, fast=fast):
            asked[fast].append(now.copy())
            return False

        out[fast] = refine(tr, field, panda, RefineConfig(fast=fast, **cfg), done=done)
    assert np.abs(out[False] - tr).max() > 0.05  # it moved
    np.testing.assert_allclose(out[True], out[False], atol=1e-4)
    np.testing.assert_array_equal(out[True][:, [0, -1]], tr[:, [0, -1]])  # ends as given
    assert len(asked[True]) == len(asked[False]) == 3  # at steps 4, 8 and 12
    for x, y in zip(asked[True], asked[False]):
        np.testing.assert_allclose(x, y, atol=1e-4)
    # a clock that has run out: neither takes a step (both return the plans as started)
    cut = {f: refine(tr, field, panda, RefineConfig(fast=f, **cfg), stop=lambda: True)
           for f in (False, True)}  # fmt: skip
    np.testing.assert_allclose(cut[True], cut[False], atol=1e-6)


def _occupied(rng, shape, n):
    occ = np.zeros(shape, bool)
    occ[tuple(rng.integers(0, shape, (n, 3)).T)] = True
    occ[2:9, 3:12, 4:6] = True  # a slab, and a closed box with a hollow inside
    occ[10:20, 5:15, 8:18] = True
    occ[12:18, 7:13, 10:16] = False
    return occ


def test_nearest_cell_matches_scipy():
    from scipy.ndimage import distance_transform_edt

    from cdmp.cascade.refine_nb import nearest_cell_nb

    rng = np.random.default_rng(0)
    occ = _occupied(rng, (23, 17, 29), 30)
    d2, idx = nearest_cell_nb(occ)
    ref = distance_transform_edt(~occ)
    np.testing.assert_allclose(np.sqrt(d2), ref, atol=1e-9)
    assert occ[idx[0], idx[1], idx[2]].all()  # each index is an occupied cell ...
    grid = np.indices(occ.shape)
    np.testing.assert_allclose(((grid - idx) ** 2).sum(0), d2)  # ... at that distance
    none, _ = nearest_cell_nb(np.zeros((3, 4, 5), bool))
    assert (none >= 1e29).all()


def test_enclosed_matches_scipy():
    from scipy.ndimage import binary_fill_holes

    from cdmp.cascade.refine_nb import enclosed_nb

    occ = _occupied(np.random.default_rng(1), (23, 17, 29), 10)
    core = ~occ
    got = enclosed_nb(core)
    np.testing.assert_array_equal(got, binary_fill_holes(~core) & core)
    assert got.sum() == 6 * 6 * 6  # the box's hollow


@pytest.mark.parametrize("signed", [False, True])
def test_point_field_matches_scipy(signed):
    """The numba field against scipy's: equal, but where two cells tie as nearest (each
    kernel may pick its own, and the distance is to a point of that cell: the two differ by
    less than a cell's diagonal)."""
    from cdmp.geometry.sampling3d import surface_grid
    from cdmp.types import Cuboid

    obstacles = [Cuboid((0.5, 0.1, 0.3), (0.3, 0.4, 0.25), (0.96, 0.0, 0.0, 0.28)),
                 Cuboid((0.0, 0.0, -0.05), (1.6, 1.6, 0.02)),
                 Cuboid((-0.4, 0.2, 0.4), (0.3, 0.012, 0.5))]  # fmt: skip
    pts = surface_grid(obstacles, 0.02)
    pts = pts + np.random.default_rng(2).normal(0, 0.004, pts.shape)  # off the grid's cells
    within = np.array([[-1.0, -1.0, -0.5], [1.0, 1.0, 1.0]])
    fast = DistanceField.from_points(pts, within=within, signed=signed)
    slow = DistanceField.from_points(pts, within=within, signed=signed, fast=False)
    assert fast.signed == slow.signed == signed
    np.testing.assert_array_equal(fast.lo, slow.lo)
    a, b = fast.values.numpy(), slow.values.numpy()
    assert a.shape == b.shape and a.dtype == b.dtype == np.float32
    np.testing.assert_array_equal(np.sign(a), np.sign(b))
    same = np.abs(a - b) < 1e-5
    assert same.mean() > 0.85
    assert np.abs(a - b).max() < 0.02 * np.sqrt(3)
    assert (a < 0).any() == signed
