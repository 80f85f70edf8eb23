import numpy as np
from scipy.spatial import cKDTree

from cdmp.geometry.shapes3d import Scene3D, sdf_np
from cdmp.learned.observe import observe_points, observe_points_rows
from cdmp.robots.panda.bullet import random_primitives
from cdmp.robots.panda.kinematics import NEUTRAL
from cdmp.robots.panda.surface import robot_points
from cdmp.scenes import PandaDomain
from cdmp.types import Cuboid, Problem


def test_observation_is_labelled_and_on_surfaces():
    rng = np.random.default_rng(3)
    obs = [Cuboid((0.6, 0.0, 0.2), (0.2, 0.3, 0.4))]
    pts = observe_points(obs, NEUTRAL, rng, 512, 256, noise=0.0, dropout=0.3)
    assert pts.shape == (768, 4)
    assert (pts[:256, 3] == 0).all() and (pts[256:, 3] == 1).all()
    np.testing.assert_allclose(sdf_np(Scene3D.from_obstacles(obs), pts[256:, :3]), 0, atol=1e-9)


def test_batched_observation_matches_the_per_scene_one():
    """Same distribution as observe_points: points on each primitive in proportion to its
    area (told apart by each primitive's own SDF), robot points from the same surface set."""
    rng = np.random.default_rng(4)
    probs = [
        Problem(f"p{i}", random_primitives(rng, int(rng.integers(1, 7))), q, q)
        for i, q in enumerate(rng.uniform(-1, 1, (3, 7)) * 0.5 + NEUTRAL)
    ]
    arrays = PandaDomain().pack(probs)
    n_scene, n_robot = 6000, 300
    clouds = observe_points_rows(arrays, np.stack([p.start for p in probs]), rng, n_scene, n_robot)
    assert clouds.shape == (3, n_scene + n_robot, 4)
    for i, pr in enumerate(probs):
        ref = observe_points(pr.obstacles, pr.start, rng, n_scene, n_robot)
        assert (clouds[i, :n_robot, 3] == 0).all() and (clouds[i, n_robot:, 3] == 1).all()

        def shares(pts):
            own = np.stack([np.abs(sdf_np(Scene3D.from_obstacles([o]), pts)) for o in pr.obstacles])
            assert own.min(0).max() < 1e-9  # every point on some primitive's surface
            return np.bincount(own.argmin(0), minlength=len(pr.obstacles)) / len(pts)

        np.testing.assert_allclose(
            shares(clouds[i, n_robot:, :3]), shares(ref[n_robot:, :3]), atol=0.03
        )
        # robot points: all from the fixed surface set at this configuration
        every = robot_points(pr.start, 4096, np.random.default_rng(0))
        d = cKDTree(every).query(clouds[i, :n_robot, :3])[0]
        assert d.max() < 1e-9


def test_the_image_check_errs_at_corners_and_a_margin_of_two_thirds_of_a_pixel_covers_it():
    """States within 2 px of an obstacle in 60 nav2d scenes: at the learned plans' margin
    (0.01, a third of a pixel) the image check calls a few colliding ones free (its distance
    estimate is an upper bound, wrong near box corners); at 0.65 px, none
    (benchmarks/image_agreement.py measures both ways on more scenes)."""
    from cdmp.learned.observe import ImageChecker, observe_image
    from cdmp.robots import Disk2D
    from cdmp.scenes import make_domain

    d, robot = make_domain("nav2d"), Disk2D(0.03)
    g = np.random.default_rng(0)
    px = 2 / 64
    missed = {0.01: 0, 0.65 * px: 0}
    colliding = 0
    for i in range(60):
        p = d.sample(1000, i)
        truth = robot.bind(p.obstacles)
        img = observe_image(p, robot.bounds, 64)
        cand = g.uniform(-0.97, 0.97, size=(20000, 2))
        near = cand[np.abs(truth.clearance(cand)) <= 2 * px]
        bad = ~truth.states_valid(near)
        colliding += bad.sum()
        for margin in missed:
            check = ImageChecker.from_image(img, robot.bounds, 0.03, margin)
            missed[margin] += int((check.states_valid(near) & bad).sum())
    assert colliding > 10_000
    assert missed[0.01] > 0  # the test can tell a check that lets collisions through
    assert missed[0.65 * px] == 0


def test_a_finer_check_image_with_two_thirds_of_its_pixel_lets_nothing_through():
    """observed_checker rendering its own 256² image (margin 0.65 of its pixel): no colliding
    near-contact state or short motion called free in 40 scenes, and fewer free states
    called colliding than the network's 64² image at the margin that is safe there."""
    from cdmp.cascade.model import CascadeConfig
    from cdmp.learned.observe import ImageChecker, observe_image, observed_checker
    from cdmp.robots import Disk2D
    from cdmp.scenes import make_domain

    d, robot = make_domain("nav2d"), Disk2D(0.03)
    cfg = CascadeConfig()
    g = np.random.default_rng(1)
    px = 2 / 64
    missed = extra_fine = extra_coarse = colliding = 0
    for i in range(40):
        p = d.sample(2000, i)
        truth = robot.bind(p.obstacles)
        img = observe_image(p, robot.bounds, 64)
        fine = observed_checker(img, robot, cfg, 0.65 * 2 / 256, p, 256)
        assert fine.grid.shape == (256, 256) and fine.step == 0.25 * px
        coarse = ImageChecker.from_image(img, robot.bounds, 0.03, 0.65 * px)
        cand = g.uniform(-0.97, 0.97, size=(20000, 2))
        near = cand[np.abs(truth.clearance(cand)) <= 2 * px]
        ends = np.clip(near + g.normal(0, px, near.shape), -0.97, 0.97)
        bad, free = ~truth.states_valid(near), truth.states_valid(near)
        bad_m = ~truth.motions_valid(near, ends)
        colliding += bad.sum()
        missed += int((fine.states_valid(near) & bad).sum())
        missed += int((fine.motions_valid(near, ends) & bad_m).sum())
        extra_fine += int((~fine.states_valid(near) & free).sum())
        extra_coarse += int((~coarse.states_valid(near) & free).sum())
    assert colliding > 5000
    assert missed == 0
    assert extra_fine < 0.8 * extra_coarse


def test_the_drawn_check_lets_nothing_through_at_the_ends_of_slivers_thinner_than_a_pixel():
    """Walls a fraction of a pixel thick (as a narrow passage's generator can leave between
    two gaps), at sub-pixel offsets: at the end of such a sliver the nearest recorded centre
    can lie a pixel off the way to it, and the image drawn as it is, at two thirds of a
    pixel's margin, calls some colliding states free; drawn with the obstacles grown by half
    a pixel (given back in the check, as the planners' drawn check is), none."""
    from cdmp.cascade.model import CascadeConfig
    from cdmp.learned.observe import ImageChecker, observe_image, observed_checker
    from cdmp.robots import Disk2D
    from cdmp.types import Box2D

    robot, cfg = Disk2D(0.03), CascadeConfig()
    g = np.random.default_rng(3)
    px = 2 / 256
    margin = 0.65 * px
    missed_drawn = missed_plain = colliding = 0
    for i in range(30):
        walls = []
        for _ in range(6):
            c = g.uniform(-0.8, 0.8, size=2)
            t, w = g.uniform(0.05, 0.5) * px, g.uniform(0.05, 0.3)
            walls.append(Box2D(tuple(c), (w, t) if g.random() < 0.5 else (t, w)))
        p = Problem(f"s{i}", walls, np.zeros(2), np.zeros(2))
        truth = robot.bind(p.obstacles)
        drawn = observed_checker(observe_image(p, robot.bounds, 64), robot, cfg, margin, p, 256)
        plain = ImageChecker.from_image(observe_image(p, robot.bounds, 256), robot.bounds, 0.03,
                                        margin)  # fmt: skip
        cand = g.uniform(-0.97, 0.97, size=(40000, 2))
        near = cand[np.abs(truth.clearance(cand)) <= 2 * px]
        bad = ~truth.states_valid(near)
        colliding += bad.sum()
        missed_drawn += int((drawn.states_valid(near) & bad).sum())
        missed_plain += int((plain.states_valid(near) & bad).sum())
    assert colliding > 10_000
    assert missed_plain > 0  # the test can tell a check that lets collisions through
    assert missed_drawn == 0


def test_the_image_kernel_equals_the_minimum_over_every_occupied_pixel():
    """image_clear_nb (pixels around each state) against a brute-force minimum over every
    occupied centre, and never more permissive than the k nearest centres (distance)."""
    from cdmp.learned.observe import ImageChecker, observe_image
    from cdmp.robots import Disk2D
    from cdmp.scenes import make_domain

    d, robot = make_domain("nav2d"), Disk2D(0.03)
    g = np.random.default_rng(5)
    for i in range(5):
        img = observe_image(d.sample(11, i), robot.bounds, 64)
        check = ImageChecker.from_image(img, robot.bounds, 0.03, 0.01)
        q = g.uniform(-0.97, 0.97, size=(3000, 2))
        rows, cols = np.nonzero(img > 0)
        px = 2 / 64
        centres = np.c_[-1 + (cols + 0.5) * px, 1 - (rows + 0.5) * px]
        brute = (np.linalg.norm(q[:, None] - centres[None], axis=2)
                 + check.grid[rows, cols][None]).min(axis=1) > 0.04  # fmt: skip
        got = check.states_valid(q)
        np.testing.assert_array_equal(got, brute)
        assert not (got & ~(check.distance(q) > 0.04)).any()
        assert 0 < got.sum() < len(q)


def test_many_plans_at_once_get_the_violations_of_each_alone():
    """violations_many (one batched call) against violations plan by plan (the reference),
    for the image check (sampled motions), the cloud check and an exact checker."""
    from cdmp.learned.observe import (
        CloudChecker,
        ImageChecker,
        observe_cloud,
        observe_image,
        violations,
        violations_many,
    )
    from cdmp.robots import Disk2D
    from cdmp.robots.panda.robot import Panda
    from cdmp.scenes import make_domain

    g = np.random.default_rng(3)
    d, robot = make_domain("nav2d"), Disk2D(0.03)
    p = d.sample(7, 0)
    img = observe_image(p, robot.bounds, 64)
    plans = np.cumsum(g.normal(size=(9, 20, 2)) * 0.04, axis=1) + g.uniform(-0.5, 0.5, (9, 1, 2))
    plans[3, 5:] = plans[3, 5]  # a plan that stops: zero-length motions
    for checker in (
        ImageChecker.from_image(img, robot.bounds, 0.03, 0.01),
        robot.bind(p.obstacles),
    ):
        many = violations_many(checker, plans)
        alone = np.stack([violations(checker, t) for t in plans])
        np.testing.assert_array_equal(many, alone)
        assert many.any() and not many.all()
    pd = make_domain("panda-tabletop")
    pp = pd.sample(2, 0)
    panda = Panda()
    cloud = CloudChecker(observe_cloud(pp, g, 2048, 256), panda, 0.01)
    arm = pp.start + np.cumsum(g.normal(size=(4, 6, 7)) * 0.15, axis=1)
    np.testing.assert_array_equal(
        violations_many(cloud, arm), np.stack([violations(cloud, t) for t in arm])
    )


def test_each_sampled_motion_gets_its_own_count_of_states():
    """sampled_motions_valid (one call, each motion at its own count) against a loop that
    samples each motion alone at ``max(2, ceil(length / step) + 1)`` evenly spaced states;
    and the states it asks about are exactly those (no motion sampled at another's count)."""
    from cdmp.learned.observe import sampled_motions_valid

    g = np.random.default_rng(11)
    qa = g.uniform(-1, 1, (200, 2))
    qb = qa + g.normal(size=(200, 2)) * g.choice([0.001, 0.05, 0.6], (200, 1))
    qb[7] = qa[7]  # a motion of no length
    step = 0.02

    def valid(q):  # free outside a disk of radius 0.4 about the origin
        return np.linalg.norm(q, axis=1) > 0.4

    for metric in ("l2", "max"):
        asked: list[np.ndarray] = []

        def counted(q):
            asked.append(q)
            return valid(q)

        got = sampled_motions_valid(counted, qa, qb, step, 2, metric)
        ref, pts = [], []
        for a, b in zip(qa, qb):
            d = np.linalg.norm(b - a) if metric == "l2" else np.abs(b - a).max()
            s = np.linspace(0, 1, max(2, int(np.ceil(d / step)) + 1))
            q = a + s[:, None] * (b - a)
            ref.append(valid(q).all())
            pts.append(q)
        np.testing.assert_array_equal(got, ref)
        assert len(asked) == 1
        np.testing.assert_allclose(asked[0], np.vstack(pts), atol=1e-12)
        assert 0 < np.sum(ref) < len(ref)
    assert sampled_motions_valid(valid, qa[:0], qb[:0], step, 2, "l2").shape == (0,)
