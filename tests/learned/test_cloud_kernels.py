"""The point-cloud check's numba kernels against slow references."""

import numpy as np
from scipy.spatial import cKDTree

from cdmp.learned.observe import CloudChecker, observe_cloud
from cdmp.robots.panda.robot import Panda
from cdmp.scenes import make_domain


def _reference_clear(model, pts, q, margin):
    """Every sphere more than radius + margin from every point (a KD-tree, numpy FK)."""
    w = model.centres_np(q)
    d, _ = cKDTree(pts).query(w.reshape(-1, 3))
    return (d.reshape(len(q), -1) > model.s_local[:, 3] + margin).all(axis=1)


def test_states_and_motions_equal_the_reference():
    g = np.random.default_rng(0)
    panda = Panda()
    m = panda.model
    d = make_domain("panda-mixed")
    for i in range(3):
        p = d.sample(5, i)
        check = CloudChecker(observe_cloud(p, g, 1024, 128), panda, 0.01)
        pts = check.points
        q = p.start + g.normal(0, 0.4, (400, 7))
        ref = _reference_clear(m, pts, q, 0.01) & check.alone.states_valid(q)
        got = check.states_valid(q)
        np.testing.assert_array_equal(got, ref)
        assert 0 < got.sum() < len(q)
        # motions: each at its own count of samples, every sample as a state
        qa = q[:200]
        qb = qa + g.normal(0, 0.15, qa.shape) * g.integers(1, 4, (len(qa), 1))
        res = panda.resolution
        want = []
        for a, b in zip(qa, qb):
            n = max(2, int(np.ceil(np.abs(b - a).max() / res)) + 1)
            s = np.linspace(0, 1, n)[:, None]
            states = (1 - s) * a + s * b
            want.append(bool((_reference_clear(m, pts, states, 0.01)
                              & check.alone.states_valid(states)).all()))  # fmt: skip
        got = check.motions_valid(qa, qb)
        np.testing.assert_array_equal(got, np.array(want))
        assert 0 < got.sum() < len(qa)


def test_an_empty_cloud_leaves_the_robots_own_check():
    panda = Panda()
    check = CloudChecker(np.zeros((0, 4)), panda, 0.01)
    q = np.random.default_rng(1).uniform(panda.lower, panda.upper, (200, 7))
    np.testing.assert_array_equal(check.states_valid(q), check.alone.states_valid(q))
    qa, qb = q[:-1], q[:-1] + 0.05
    want = [check.alone.states_valid(np.linspace(a, b, 4)).all() for a, b in zip(qa, qb)]
    np.testing.assert_array_equal(check.motions_valid(qa, qb), want)  # 0.05 rad: 4 samples
