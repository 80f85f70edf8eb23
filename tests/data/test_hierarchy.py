import numpy as np
import pytest
import torch

from cdmp.data.hierarchy import (
    coarse_windows,
    densify,
    resample_index,
    stitch,
    subsample,
    subsample_offsets,
)


def _traj():
    return np.arange(65, dtype=float)[None, :, None] * np.ones((1, 1, 2))  # state i = [i, i]


def test_subsample_offsets_are_right():
    t = _traj()
    np.testing.assert_array_equal(subsample(t, 8, 0)[0, :, 0], [0, 8, 16, 24, 32, 40, 48, 56, 64])
    np.testing.assert_array_equal(subsample(t, 8, 3)[0, :, 0], [3, 11, 19, 27, 35, 43, 51, 59, 64])
    np.testing.assert_array_equal(subsample(t, 16, 5)[0, :, 0], [5, 21, 37, 53, 64])
    # distinct offsets give distinct coarse trajectories of the same length
    outs = {tuple(subsample(t, 8, o)[0, :, 0]) for o in range(8)}
    assert len(outs) == 8 and all(len(o) == 9 for o in outs)
    per_row = subsample_offsets(np.repeat(t, 3, 0), 8, np.array([0, 3, 7]))
    for i, o in enumerate([0, 3, 7]):
        np.testing.assert_array_equal(per_row[i], subsample(t, 8, o)[0])
    with pytest.raises(ValueError):
        subsample(t, 7)


def test_windows_densify_stitch():
    coarse = torch.tensor(subsample(_traj(), 8, 0), dtype=torch.float32)
    w = coarse_windows(coarse)
    assert w.shape == (1, 4, 3, 2)
    np.testing.assert_array_equal(w[0, 1, :, 0], [16, 24, 32])
    d = densify(w.reshape(4, 3, 2), 8)
    assert d.shape == (4, 17, 2)
    np.testing.assert_allclose(d[1, :, 0].numpy(), np.arange(16, 33))
    full = stitch(d.reshape(1, 4, 17, 2))
    np.testing.assert_allclose(full[0].numpy(), _traj()[0])
    r = resample_index(full, 5)
    np.testing.assert_allclose(r[0, :, 0].numpy(), [0, 16, 32, 48, 64])
