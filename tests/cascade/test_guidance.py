import numpy as np
import torch

from cdmp.cascade.guidance import image_distance_field, observed_guide
from cdmp.cascade.model import Cascade, CascadeConfig
from cdmp.geometry import Scene2D
from cdmp.geometry.shapes2d import sdf
from cdmp.learned.observe import observe_image
from cdmp.types import Circle, Problem

BOUNDS = np.array([[-1.0, -1.0], [1.0, 1.0]])


def test_image_distance_field_follows_the_true_signed_distance():
    p = Problem("f", [Circle((0.2, -0.1), 0.3)], np.zeros(2), np.ones(2))
    img = observe_image(p, BOUNDS, 64)
    px = 2.0 / 64
    field = image_distance_field(img, px).numpy()
    # pixel centres, row 0 at the top
    c = -1 + (np.arange(64) + 0.5) * px
    xs, ys = np.meshgrid(c, c[::-1])
    truth = sdf(Scene2D.from_obstacles(p.obstacles), np.c_[xs.ravel(), ys.ravel()]).reshape(64, 64)
    assert np.all(np.sign(field[np.abs(truth) > px]) == np.sign(truth[np.abs(truth) > px]))
    assert np.abs(field - truth).max() < 1.5 * px  # centre-to-centre: within a pixel or so


def test_observed_guide_pushes_guided_rows_out_and_leaves_the_others():
    c = Cascade(CascadeConfig(steps=(1, 8), dims=(16, 32, 64), obs_dim=32))
    p = Problem("g", [Circle((0.0, 0.0), 0.2)], np.array([-0.7, 0.05]), np.array([0.7, 0.05]))
    img = observe_image(p, BOUNDS, 64)
    guide = observed_guide(img, c, radius=0.03, clearance=0.03, weight=0.1, every=2)
    # four straight coarse plans through the disk, slightly apart
    x = torch.linspace(-0.7, 0.7, 9)
    ys = [torch.full_like(x, 0.05 + 0.02 * i) for i in range(4)]
    plans = torch.stack([torch.stack([x, y], -1) for y in ys])
    scene = Scene2D.from_obstacles(p.obstacles)

    def depth(b):  # how far inside the obstacle the plan's motions go (8 points each), summed
        s = torch.linspace(0, 1, 9)[:-1, None, None]
        pts = (b[:-1] + s * (b[1:] - b[:-1])).reshape(-1, 2).numpy().astype(np.float64)
        return float(np.clip(0.03 - sdf(scene, pts), 0, None).sum())

    out = plans
    for _ in range(5):  # as over the sampler's steps
        out = guide(out, 0)
    torch.testing.assert_close(out[1::2], plans[1::2])  # unguided rows: untouched
    torch.testing.assert_close(out[:, [0, -1]], plans[:, [0, -1]])  # ends: fixed
    for i in (0, 2):
        assert depth(out[i]) < 0.5 * depth(plans[i])
