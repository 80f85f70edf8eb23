"""Small helpers of cdmp.types: the batched path length against the one-plan reference."""

import numpy as np

from cdmp.types import path_length, path_lengths


def test_path_lengths_are_each_plans_path_length():
    rng = np.random.default_rng(0)
    trajs = rng.normal(size=(5, 9, 7))
    got = path_lengths(trajs)
    assert got.shape == (5,)
    assert np.allclose(got, [path_length(t) for t in trajs], rtol=0, atol=1e-12)
    assert path_lengths(np.zeros((3, 1, 2))).tolist() == [0.0, 0.0, 0.0]
