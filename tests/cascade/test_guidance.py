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


def test_observed_cloud_guide_moves_the_arm_out_of_the_points_and_leaves_the_others():
    """The Panda's top-level guide: the spheres, placed by the differentiable kinematics along
    each motion, pushed out of the observed points of a plate the middle state reaches into."""
    from cdmp.cascade.guidance import observed_cloud_guide
    from cdmp.cascade.refine import DistanceField
    from cdmp.learned.observe import observe_points
    from cdmp.robots import make_robot
    from cdmp.types import Cuboid

    robot = make_robot("panda")
    rng = np.random.default_rng(0)
    spheres = robot.model.torch_spheres
    a, mid, b = (torch.tensor(q, dtype=torch.float32) for q in rng.uniform(-0.5, 0.5, (3, 7)))
    hand = spheres.centres(mid[None])[0, -1].numpy()  # the last sphere: on the hand
    box = Cuboid(tuple(hand + [0.0, 0.0, -0.02]), (0.2, 0.2, 0.01))  # a plate the hand is in
    cloud = observe_points([box], a.numpy(), rng, 4096, 0)[:, :3]
    field = DistanceField.from_points(cloud)
    r = spheres.s_local[:, 3]

    class Same:  # plans already in joint units
        denorm = staticmethod(lambda x: x)

    guide = observed_cloud_guide(field, Same, robot, clearance=0.02, weight=2.0, every=2)
    plans = torch.stack([torch.stack([a, mid, b])] * 2)  # (2, 3, 7)

    def depth(p):  # the spheres' hinge along the two motions (8 points each), summed
        s = torch.linspace(0, 1, 9)[:-1, None, None]
        q = (p[:-1] + s * (p[1:] - p[:-1])).reshape(-1, 7)
        return float(torch.relu(0.02 - (field(spheres.centres(q)) - r)).sum())

    out = plans
    for _ in range(5):
        out = guide(out, 0)
    assert depth(plans[0]) > 1.0  # the hand reaches into the plate
    assert depth(out[0]) < 0.3 * depth(plans[0])
    torch.testing.assert_close(out[1], plans[1])  # an unguided row: untouched
    torch.testing.assert_close(out[:, [0, -1]], plans[:, [0, -1]])  # ends: fixed
