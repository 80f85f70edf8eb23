import numpy as np
import torch

from cdmp.geometry import Scene2D, render_occupancy, sample_surface_points, sdf, sdf_np
from cdmp.geometry.torch2d import sdf_torch
from cdmp.types import Box2D, Circle
from tests.conftest import random_scene


def _outline(o, n=4000):
    """Dense points on an obstacle's outline, and an inside test: the brute-force reference."""
    if isinstance(o, Circle):
        a = np.linspace(0, 2 * np.pi, n, endpoint=False)
        pts = np.c_[np.cos(a), np.sin(a)] * o.radius + o.center

        def inside(p):
            return np.linalg.norm(p - o.center, axis=1) < o.radius
    else:
        hx, hy = o.size[0] / 2, o.size[1] / 2
        t = np.linspace(0, 1, n // 4, endpoint=False)[:, None]
        corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        local = np.concatenate(
            [corners[i] + t * (corners[(i + 1) % 4] - corners[i]) for i in range(4)]
        )
        c, s = np.cos(o.angle), np.sin(o.angle)
        rot = np.array([[c, -s], [s, c]])
        pts = local @ rot.T + o.center

        def inside(p):
            q = (p - o.center) @ rot
            return (np.abs(q[:, 0]) < hx) & (np.abs(q[:, 1]) < hy)

    return pts, inside


def brute_sdf(obstacles, p):
    """Union SDF from dense outlines: min distance to outline, negative if inside any."""
    dists, ins = [], np.zeros(len(p), bool)
    for o in obstacles:
        pts, inside = _outline(o)
        d = np.linalg.norm(p[:, None] - pts[None], axis=2).min(axis=1)
        i = inside(p)
        ins |= i
        dists.append(np.where(i, -d, d))
    dists = np.stack(dists)
    # outside everything: the nearest outline; inside: the deepest (most negative) one
    return np.where(ins, dists.min(axis=0), np.abs(dists).min(axis=0))


def test_sdf_matches_brute_force(rng):
    for _ in range(5):
        obs = random_scene(rng, 6)
        scene = Scene2D.from_obstacles(obs)
        p = rng.uniform(-1, 1, (400, 2))
        ref = brute_sdf(obs, p)
        # outline spacing is <= ~1e-3, so the brute force is that accurate
        np.testing.assert_allclose(sdf_np(scene, p), ref, atol=2e-3)
        np.testing.assert_allclose(sdf(scene, p), sdf_np(scene, p), atol=1e-12)


def test_sdf_exact_values():
    scene = Scene2D.from_obstacles(
        [Box2D((0.0, 0.0), (0.4, 0.2), np.pi / 2), Circle((0.8, 0.0), 0.1)]
    )
    p = np.array([[0.0, 0.0], [0.3, 0.0], [0.0, 0.5], [0.8, 0.0], [0.5, 0.0]])
    # the box is rotated 90 degrees: half extents 0.1 along x, 0.2 along y
    np.testing.assert_allclose(sdf(scene, p), [-0.1, 0.2, 0.3, -0.1, 0.2], atol=1e-12)


def test_empty_scene_is_free():
    scene = Scene2D.from_obstacles([])
    assert np.all(np.isinf(sdf(scene, np.zeros((3, 2)))))


def test_torch_matches_numpy_and_is_differentiable(rng):
    obs = random_scene(rng, 7)
    scene = Scene2D.from_obstacles(obs)
    p = rng.uniform(-1, 1, (300, 2))
    pt = torch.tensor(p[None], dtype=torch.float64)
    out = sdf_torch(pt, torch.tensor(scene.boxes[None]), torch.tensor(scene.circles[None]))
    np.testing.assert_allclose(out[0].numpy(), sdf_np(scene, p), atol=1e-5)
    x = torch.tensor(p[:20][None], dtype=torch.float64, requires_grad=True)
    b = torch.tensor(scene.boxes[None])
    c = torch.tensor(scene.circles[None])
    assert torch.autograd.gradcheck(lambda x: sdf_torch(x, b, c), (x,), atol=1e-5)


def test_torch_masks_padding():
    b = torch.tensor([[[0.0, 0.0, 0.1, 0.1, 1.0, 0.0], [0.5, 0.5, 0.1, 0.1, 1.0, 0.0]]])
    c = torch.zeros((1, 0, 3))
    p = torch.tensor([[[0.5, 0.5]]])
    full = sdf_torch(p, b, c)
    masked = sdf_torch(p, b, c, box_mask=torch.tensor([[True, False]]))
    assert full.item() < 0 < masked.item()


def test_surface_points_lie_on_outlines(rng):
    scene = Scene2D.from_obstacles(random_scene(rng, 8))
    pts = sample_surface_points(scene, 2000, rng)
    assert pts.shape == (2000, 2)
    # on some outline: sdf of that obstacle is 0, so the union sdf is <= 0 and near 0 unless
    # the point is buried inside another obstacle
    d = sdf_np(scene, pts)
    assert np.all(d <= 1e-9)
    assert np.mean(np.abs(d) < 1e-9) > 0.5


def test_render_occupancy():
    scene = Scene2D.from_obstacles([Box2D((0.5, 0.5), (0.5, 0.5), 0.0)])
    img = render_occupancy(scene, np.array([[-1, -1], [1, 1]]), 64)
    assert img.shape == (64, 64) and img.dtype == np.float32
    assert img[16, 48] == 1.0  # top right quadrant: the box
    assert img[48, 16] == 0.0
    thin = Scene2D.from_obstacles([Box2D((0.0, 0.0), (0.005, 1.5), 0.0)])
    assert render_occupancy(thin, np.array([[-1, -1], [1, 1]]), 64).max() > 0.05
