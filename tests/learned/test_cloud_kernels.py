"""The point-cloud check's numba kernels against slow references."""

import numpy as np
from scipy.spatial import cKDTree

from cdmp.learned.observe import CloudChecker, observe_cloud
from cdmp.robots.panda.robot import Panda
from cdmp.scenes import make_domain


def LEGACY():  # noqa: N802
    """The Panda whose spheres are its geometry: the kernels against exact sphere references
    (MoveIt's, whose spheres an exact check confirms, where it differs)."""
    return Panda(description="legacy")


def _reference_clear(model, pts, q, margin):
    """Every sphere of a moving link (not the base, link 0) more than radius + margin from
    every point (a KD-tree, numpy FK)."""
    moving = model.s_link > 0
    w = model.centres_np(q)[:, moving]
    d, _ = cKDTree(pts).query(w.reshape(-1, 3))
    return (d.reshape(len(q), -1) > model.s_local[moving, 3] + margin).all(axis=1)


def _states(a, b, res):
    """The motion ``a -> b`` at ``max(2, ceil(max|b - a| / res) + 1)`` evenly spaced states."""
    n = max(2, int(np.ceil(np.abs(b - a).max() / res)) + 1)
    s = np.linspace(0, 1, n)[:, None]
    return (1 - s) * a + s * b


def test_states_and_motions_equal_the_reference():
    g = np.random.default_rng(0)
    panda = LEGACY()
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
        # motions: certified by advancement; the reference samples each 50 times more finely
        # than the robot's resolution: nothing certified may touch there, and little that is
        # clear there is refused (only a graze within a hair of the margin)
        qa = q[:200]
        qb = qa + g.normal(0, 0.15, qa.shape) * g.integers(1, 4, (len(qa), 1))
        fine = [_states(a, b, panda.resolution / 50) for a, b in zip(qa, qb)]
        want = np.array([bool(_reference_clear(m, pts, q, 0.01).all()
                              and check.alone.motions_valid(a[None], b[None])[0])
                         for q, a, b in zip(fine, qa, qb)])  # fmt: skip
        got = check.motions_valid(qa, qb)
        assert not (got & ~want).any()
        assert (want & ~got).sum() <= 0.02 * want.sum()
        assert 0 < got.sum() < len(qa)
        # sampled (screening, search): each motion at its own count of samples
        sampled = check.for_search()
        at = [_states(a, b, panda.resolution) for a, b in zip(qa, qb)]
        want = [bool(_reference_clear(m, pts, q, 0.01).all() and check.alone.states_valid(q).all())
                for q in at]  # fmt: skip
        np.testing.assert_array_equal(sampled.motions_valid(qa, qb), np.array(want))
        fn = sampled.motion_fn()  # a tree search's one-motion test: the same answers
        np.testing.assert_array_equal([fn(a, b) for a, b in zip(qa, qb)], want)
        # ranking: the same samples against the points, the robot's own check at the ends
        # only, so never stricter than the search's (a lower bound of the full check's)
        ranked = check.for_ranking().motions_valid(qa, qb)
        ends = check.alone.states_valid(qa) & check.alone.states_valid(qb)
        points = np.array([bool(_reference_clear(m, pts, q, 0.01).all()) for q in at])
        np.testing.assert_array_equal(ranked, points & ends)
        assert not (np.array(want) & ~ranked).any()


def test_an_empty_cloud_leaves_the_robots_own_check():
    panda = LEGACY()
    check = CloudChecker(np.zeros((0, 4)), panda, 0.01)
    q = np.random.default_rng(1).uniform(panda.lower, panda.upper, (200, 7))
    np.testing.assert_array_equal(check.states_valid(q), check.alone.states_valid(q))
    qa, qb = q[:-1], q[:-1] + 0.05
    np.testing.assert_array_equal(check.motions_valid(qa, qb), check.alone.motions_valid(qa, qb))


def test_the_base_is_not_checked_against_the_cloud():
    """Points where only the base (link 0, no joint moves it) reaches: every state stays
    valid; the same points at the hand make the start collide."""
    panda = LEGACY()
    m = panda.model
    q = np.array([[0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]])  # "ready"
    assert panda.bind([]).states_valid(q).all()
    w = m.centres_np(q)[0]
    r = m.s_local[:, 3]
    base = w[m.s_link == 0] - np.c_[0, 0, 0.9][0] * r[m.s_link == 0, None]  # under the base
    d = np.linalg.norm(w[m.s_link > 0][:, None] - base[None], axis=-1) - r[m.s_link > 0, None]
    assert d.min() > 0.01  # no moving sphere is near them
    assert CloudChecker(base, panda, 0.01).states_valid(q).all()
    hand = w[m.s_link == m.s_link.max()]
    assert not CloudChecker(hand, panda, 0.01).states_valid(q).any()


def test_the_checks_own_dense_look_lets_no_collision_through():
    """States and motions near the starts of fresh scenes: the network's sparse cloud (1,024
    points) calls some colliding states free; the check's own even grid (spacing 0.02), each
    sphere keeping what the grid's cover asks for 1 mm of true clearance, calls no colliding
    state free and certifies no motion the true check refuses, and calls most free ones
    free."""
    from cdmp.learned.observe import check_cover, check_points

    g = np.random.default_rng(11)
    panda = LEGACY()
    d = make_domain("panda-mixed")
    sparse_missed = dense_missed = free = dense_free = 0
    moves_missed = moves_free = moves_dense_free = 0
    for i in range(4):
        p = d.sample(77, i)
        obs = observe_cloud(p, g, 1024, 128)
        truth = panda.bind(p.obstacles)
        q = p.start + g.normal(0, 0.5, (300, 7))
        want = truth.states_valid(q)
        sparse = CloudChecker(check_points(obs, p, 0), panda, 0.01).states_valid(q)
        check = CloudChecker(check_points(obs, p, 0.02), panda, 0.001,
                             cover=check_cover(p, 0.02))  # fmt: skip
        dense = check.states_valid(q)
        sparse_missed += (sparse & ~want).sum()
        dense_missed += (dense & ~want).sum()
        free += want.sum()
        dense_free += (dense & want).sum()
        qa = q[want][:100]
        qb = qa + g.normal(0, 0.1, qa.shape)
        ok = truth.motions_valid(qa, qb)
        got = check.motions_valid(qa, qb)
        moves_missed += (got & ~ok).sum()
        moves_free += ok.sum()
        moves_dense_free += (got & ok).sum()
    assert sparse_missed > 0
    assert dense_missed == 0 and moves_missed == 0
    assert dense_free > 0.95 * free
    assert moves_dense_free > 0.9 * moves_free


def test_a_problems_own_cloud_is_checked_whole():
    """The network sees a resampled ``n_scene_points`` of a user's cloud; the check all of it."""
    from dataclasses import replace

    from cdmp.geometry.sampling3d import scene_points
    from cdmp.learned.observe import check_points

    g = np.random.default_rng(3)
    p = make_domain("panda-mixed").sample(77, 0)
    pts = scene_points(p.obstacles, 5000, g)
    own = replace(p, pointcloud=pts)
    obs = observe_cloud(own, g, 1024, 128)
    np.testing.assert_array_equal(check_points(obs, own, 0.02), pts)
    assert len(check_points(obs, p, 0.02)) > 20000
    np.testing.assert_array_equal(check_points(obs, p, 0), obs[obs[:, 3] > 0.5, :3])


def test_a_problems_own_cloud_asks_for_margins_at_its_gaps():
    """A user's cloud promises nothing: each sphere asks for the cloud's estimated gaps (the
    95th percentile of its points' nearest-neighbour distances) on top of check_margin, so a
    sparse cloud is checked more strictly than a dense one, and both more than check_margin
    alone; the even grid keeps its proven margin."""
    from dataclasses import replace

    from cdmp.geometry.sampling3d import GridCover, scene_points
    from cdmp.learned.observe import check_cover, check_points

    g = np.random.default_rng(5)
    p = make_domain("panda-mixed").sample(77, 1)
    margins = {}
    for n in (5000, 40000):
        own = replace(p, pointcloud=scene_points(p.obstacles, n, g))
        cover = check_cover(own, 0.02)
        assert cover.plain and cover.rho > 0.01
        margins[n] = CloudChecker(check_points(None, own, 0.02), LEGACY(), 0.001,
                                  cover=cover).margins  # fmt: skip
    assert (margins[5000] > margins[40000]).all() and (margins[40000] > 0.011).all()
    assert check_cover(p, 0.02) == GridCover.of(p.obstacles, 0.02)
    assert check_cover(p, 0.0) is None


def test_near_an_end_a_sphere_asks_only_for_half_the_clearance_it_has_there():
    """A grasp-like goal 5 mm from a point (the margin is 10 mm): refused without the ends,
    accepted with them; near it, each sphere asks for half its clearance at the end (room to
    leave it certified), tapering to the whole margin at ``NEAR``: states inside that are
    refused, those outside accepted; a motion out of the end is certified."""
    panda = LEGACY()
    m = panda.model
    q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    moving = m.s_link > 0
    w = m.centres_np(q0[None])[0]
    s = int(np.argmax(np.where(moving, w[:, 2], -np.inf)))  # a high sphere
    pt = (w[s] + (m.s_local[s, 3] + 0.005) * np.array([1.0, 0.0, 0.0]))[None]
    assert not CloudChecker(pt, panda, 0.01).states_valid(q0[None])[0]
    check = CloudChecker(pt, panda, 0.01, ends=q0[None])
    assert check.states_valid(q0[None])[0]

    def gaps(q):  # (N, S) each moving sphere's clearance from the point
        c = m.centres_np(q)[:, moving]
        return np.linalg.norm(c - pt[None], axis=-1) - m.s_local[moving, 3]

    relief = np.clip(0.5 * gaps(q0[None])[0], 0.0, 0.01)
    g = np.random.default_rng(0)
    q = q0 + g.normal(0, 0.02, (600, 7))
    t = np.minimum(1.0, np.abs(q - q0).max(1) / check.NEAR)[:, None]
    asks = (1 - t) * relief + t * 0.01  # (N, S)
    slack = (gaps(q) - asks).min(1)
    ok = check.states_valid(q)
    inside, outside = slack < -1e-4, (slack > 1e-4) & panda.bind([]).states_valid(q)
    assert inside.any() and not ok[inside].any()
    assert outside.any() and ok[outside].all()
    away = q0 - np.array([0.0, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0])  # the hand backs off
    assert (gaps(away[None]) > 0.02).all() and check.motions_valid(q0[None], away[None])[0]


def test_a_sphere_already_in_the_points_at_an_end_may_reach_no_deeper_near_it():
    """MoveIt's spheres cover its meshes with a few millimetres to spare, so at a grasp the
    mesh is free and a sphere may reach into the observed points: the end is still accepted
    (free by contract), and near it a state where that sphere reaches in deeper is refused,
    one where it reaches in less accepted."""
    panda = Panda()
    m = panda.model
    q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    moving = m.s_link > 0
    w = m.centres_np(q0[None])[0]
    s = int(np.argmax(np.where(moving, w[:, 2], -np.inf)))  # a high sphere
    pt = (w[s] + (m.s_local[s, 3] - 0.002) * np.array([1.0, 0.0, 0.0]))[None]  # 2 mm in
    check = CloudChecker(pt, panda, 0.01, ends=q0[None])
    assert check.states_valid(q0[None])[0]
    k = int(np.nonzero(moving)[0].tolist().index(s))
    assert check.relief[0, k] < -0.002

    def depth(q):  # how far sphere s reaches into the point
        return m.s_local[s, 3] - np.linalg.norm(m.centres_np(q)[:, s] - pt[0], axis=-1)

    g = np.random.default_rng(0)
    q = q0 + g.normal(0, 0.003, (400, 7))
    ok = check.states_valid(q)
    deeper = depth(q) > 0.002 + 2 * check.END_SLACK
    assert deeper.any() and not ok[deeper].any()
    gaps = np.linalg.norm(m.centres_np(q)[:, moving] - pt[None], axis=-1) - m.s_local[moving, 3]
    t = np.minimum(1.0, np.abs(q - q0).max(1) / check.NEAR)[:, None]
    slack = (gaps - ((1 - t) * check.relief[0] + t * check.margins)).min(1)
    outside = (slack > 1e-4) & panda.bind([]).states_valid(q)
    assert outside.any() and ok[outside].all() and not ok[slack < -1e-4].any()


def test_points_out_of_the_arms_reach_are_dropped_and_could_never_be_touched():
    panda = LEGACY()
    m = panda.model
    q = np.random.default_rng(4).uniform(panda.lower, panda.upper, (20000, 7))
    far = (np.linalg.norm(m.centres_np(q), axis=-1) + m.s_local[:, 3]).max()
    assert far <= m.max_extent < far + 0.3  # a bound, not a wild one
    pts = np.array([[m.max_extent + 0.02, 0.0, 0.0], [0.5, 0.0, 0.3]])
    assert len(CloudChecker(pts, panda, 0.01).points) == 1


def test_plans_checked_state_by_state_once_equal_states_and_motions_apart():
    """``paths_valid`` (each state checked once, the plan's states not apart) gives the
    violations that the states' and the motions' checks give apart, for the full check and
    the screening one, with states out of the limits and in self-collision among them."""
    from cdmp.learned.observe import violations, violations_many

    g = np.random.default_rng(3)
    panda = LEGACY()
    d = make_domain("panda-mixed")  # a problem whose ends the legacy spheres call free
    p = next(
        p
        for p in (d.sample(4, k) for k in range(7, 60))
        if panda.bind(p.obstacles).states_valid(np.stack([p.start, p.goal])).all()
    )
    ends = np.stack([p.start, p.goal])
    full = CloudChecker(observe_cloud(p, g, 4096, 128), panda, 0.015, ends)
    for check in (full, full.for_screening()):
        s = np.linspace(0, 1, 12)[None, :, None]
        trajs = p.start + s * (p.goal - p.start) + g.normal(0, 0.5, (40, 1, 7)) * np.sin(np.pi * s)
        trajs[:5, 6] = panda.upper + 0.05  # out of the limits
        trajs[:, 0], trajs[:, -1] = p.start, p.goal
        m, h, _ = trajs.shape
        want = ~check.states_valid(trajs.reshape(-1, 7)).reshape(m, h)
        ok = check.motions_valid(trajs[:, :-1].reshape(-1, 7), trajs[:, 1:].reshape(-1, 7))
        ok = ok.reshape(m, h - 1)
        want[:, :-1] |= ~ok
        want[:, 1:] |= ~ok
        got = violations_many(check, trajs)
        np.testing.assert_array_equal(got, want)
        assert 0 < got.any(axis=1).sum() < m  # some plans pass, some do not
        np.testing.assert_array_equal(violations(check, trajs[7]), want[7])


def test_the_point_grid_equals_its_numpy_and_scipy_reference():
    """Bucketing, counting sort and the exact distance transform in numba: the same arrays,
    bit for bit, as numpy's stable argsort and scipy's ``distance_transform_edt``, on random
    clouds, flat ones, a single point and a scene's surface grid."""
    from cdmp.geometry.sampling3d import surface_grid
    from cdmp.learned.cloud_kernels import PointGrid

    g = np.random.default_rng(3)
    clouds = [
        g.uniform(-1, 1, (3000, 3)),
        g.normal(0, 0.3, (2000, 3)),
        np.array([[0.1, -0.2, 0.3]]),
        g.uniform(0, 1, (50, 3)) * np.array([1.0, 0.0, 1.0]),  # one plane of cells
        surface_grid(make_domain("panda-mixed").sample(1, 7).obstacles, 0.03),
    ]
    for pts in clouds:
        for cell in (0.04, 0.13):
            got, want = PointGrid.build(pts, cell), PointGrid.build_reference(pts, cell)
            for a, b in zip(got.arrays(), want.arrays()):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    empty = PointGrid.build(np.zeros((0, 3)))
    assert len(empty.points) == 0 and np.isinf(empty.clear).all()


def test_with_moveits_panda_a_sampled_motion_asks_the_robots_own_check_at_its_samples():
    """MoveIt's Panda is confirmed exactly (its covering spheres overlap at the wrist in every
    configuration), so its own check cannot run in the cloud kernel: a sampled motion is the
    cloud at each sample and the robot's own state check there, the same through
    ``motions_valid``, ``motion_fn`` and ``paths_valid``."""
    g = np.random.default_rng(2)
    panda = Panda()
    p = make_domain("panda-mixed").sample(5, 0)
    check = CloudChecker(observe_cloud(p, g, 1024, 128), panda, 0.01).for_search()
    qa = p.start + g.normal(0, 0.3, (60, 7))
    qb = qa + g.normal(0, 0.1, qa.shape)
    want = [bool(check.states_valid(_states(a, b, panda.resolution)).all()) for a, b in zip(qa, qb)]
    np.testing.assert_array_equal(check.motions_valid(qa, qb), want)
    fn = check.motion_fn()
    np.testing.assert_array_equal([fn(a, b) for a, b in zip(qa, qb)], want)
    np.testing.assert_array_equal(check.paths_valid(np.stack([qa, qb], axis=1))[:, 0], want)
    assert 0 < sum(want) < len(want)


def test_the_mesh_layer_lets_no_collision_through_and_frees_what_the_spheres_cannot():
    """MoveIt's Panda (spheres that cover its meshes, fat near contact) on the check's grid
    with its supporting normals, against the exact check (the meshes): near the problems'
    starts and goals, where contact is close by design, no colliding state is called free
    and no certified motion collides, and the mesh layer frees states and motions the
    spheres alone refuse: at least three quarters of those states with the faces' cells, more
    than with the points' normals alone."""
    from cdmp.learned.observe import check_cover, check_points_normals

    g = np.random.default_rng(5)
    panda = Panda()
    d = make_domain("panda-mixed")
    totals = dict(free=0, spheres=0, mesh=0, planes=0, missed=0, moves=0, moves_spheres=0,
                  moves_mesh=0, moves_missed=0)  # fmt: skip
    for i in range(3):
        p = d.sample(31, i)
        pts, nrm = check_points_normals(None, p, 0.02)
        cover = check_cover(p, 0.02, pts)
        ends = np.stack([p.start, p.goal])
        spheres = CloudChecker(pts, panda, 0.001, ends, cover)
        mesh = CloudChecker(pts, panda, 0.001, ends, cover, nrm)
        planes = CloudChecker(pts, panda, 0.001, ends, cover, nrm.normal)
        assert mesh.mesh_layer and planes.mesh_layer and not spheres.mesh_layer
        truth = panda.bind(p.obstacles)
        q = np.repeat(ends, 60, axis=0) + g.normal(0, 0.04, (120, 7))
        want = truth.states_valid(q)
        got = mesh.states_valid(q)
        totals["free"] += want.sum()
        totals["spheres"] += spheres.states_valid(q).sum()
        totals["mesh"] += got.sum()
        by_planes = planes.states_valid(q)
        totals["planes"] += by_planes.sum()
        totals["missed"] += (got & ~want).sum() + (by_planes & ~want).sum()
        qa = q[got][:40]
        qb = qa + g.normal(0, 0.08, qa.shape)
        ok = truth.motions_valid(qa, qb)
        cert = mesh.motions_valid(qa, qb)
        totals["moves"] += ok.sum()
        totals["moves_spheres"] += spheres.motions_valid(qa, qb).sum()
        totals["moves_mesh"] += cert.sum()
        totals["moves_missed"] += (cert & ~ok).sum()
    assert totals["missed"] == 0 and totals["moves_missed"] == 0, totals
    # it frees most of the free states the spheres alone refuse, more than planes alone do
    assert totals["mesh"] - totals["spheres"] > 0.75 * (totals["free"] - totals["spheres"]), totals
    assert totals["mesh"] > totals["planes"] > totals["spheres"], totals
    assert totals["moves_mesh"] > totals["moves_spheres"], totals


def test_a_grid_keeps_the_order_it_sorted_its_points_by():
    from cdmp.learned.cloud_kernels import PointGrid

    pts = np.random.default_rng(2).uniform(-1, 1, (500, 3))
    for grid in (PointGrid.build(pts), PointGrid.build_reference(pts)):
        np.testing.assert_array_equal(grid.points, pts[grid.order])
    np.testing.assert_array_equal(PointGrid.build(pts).order, PointGrid.build_reference(pts).order)


def test_the_mesh_layer_is_a_sampling_setting_and_a_search_may_use_other_spheres():
    """``check_mesh`` and ``search_spheres`` are checked sampling settings; with the layer,
    ``search_spheres`` gives the tree search a check on those spheres (no layer), while the
    checker itself certifies with its own."""
    import pytest

    from cdmp.cascade.model import SamplingConfig
    from cdmp.learned.observe import check_cover, check_points_normals, observed_checker

    with pytest.raises(ValueError, match="check_mesh"):
        SamplingConfig().override({"check_mesh": 1})
    with pytest.raises(ValueError, match="search_spheres"):
        SamplingConfig().override({"search_spheres": "vamp"})
    assert SamplingConfig().check_mesh is False

    class Cfg:
        obs = "points"

    panda = Panda()
    p = make_domain("panda-mixed").sample(31, 0)
    pts, nrm = check_points_normals(None, p, 0.02)
    cover = check_cover(p, 0.02, pts)
    plain = observed_checker(None, panda, Cfg, 0.001, p, 0, pts, cover, nrm)
    assert plain.mesh_layer and plain.search is None
    assert len(plain.for_search().robot.model.s_link) == len(panda.model.s_link)
    tight = observed_checker(None, panda, Cfg, 0.001, p, 0, pts, cover, nrm, "urdf")
    search = tight.for_search()
    assert search.sampled and not search.mesh_layer
    assert len(search.robot.model.s_link) != len(panda.model.s_link)
    assert observed_checker(None, panda, Cfg, 0.001, p, 0, pts, cover, None, "urdf").search is None


def _brute_min(tri, f, n=200):
    """``min over triangle tri (3, 3)`` of ``f(points (K, 3)) -> (K,)`` on a fine barycentric
    grid (a slow reference: at least the exact minimum)."""
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    m = (u + v) <= 1
    x = tri[0] + u[m, None] * (tri[1] - tri[0]) + v[m, None] * (tri[2] - tri[0])
    return float(f(x).min())


def test_the_cell_bound_is_the_exact_least_over_a_triangle():
    """``_cell_sep3`` (separating axes) against a fine sampling of the triangle: ``max(|h|,
    |a| - hu, |b| - hv)`` at its least (below 0 where they touch), never above what the
    sampling finds, and close to it; and at most the triangle's distance from the cell."""
    from cdmp.learned.cloud_kernels import _cell_sep3

    g = np.random.default_rng(3)
    for _ in range(200):
        frame = np.linalg.qr(g.normal(size=(3, 3)))[0]
        nrm, ax = frame[0], frame[1:]
        gp = g.normal(size=3) * 0.1
        hu, hv = g.uniform(0.002, 0.02, 2)
        tri = gp + g.normal(size=(3, 3)) * g.uniform(0.005, 0.05)

        def psi(x):
            y = x - gp
            return np.maximum.reduce([np.abs(y @ nrm), np.abs(y @ ax[0]) - hu,
                                      np.abs(y @ ax[1]) - hv])  # fmt: skip

        def dist(x):  # to the rectangle
            y = x - gp
            a, b = np.clip(y @ ax[0], -hu, hu), np.clip(y @ ax[1], -hv, hv)
            return np.linalg.norm(y - a[:, None] * ax[0] - b[:, None] * ax[1], axis=1)

        got = _cell_sep3(tri, *gp, nrm, np.ascontiguousarray(ax), hu, hv, np.inf)
        ref = _brute_min(tri, psi)
        assert got <= ref + 1e-12
        # (touching, the gap is negative where the least is 0); the sampling's resolution
        edge = np.linalg.norm(tri - np.roll(tri, 1, axis=0), axis=1).max()
        assert max(got, 0.0) >= ref - edge / 199
        assert got <= _brute_min(tri, dist) + 1e-12


def test_the_wedge_bound_is_the_best_plane_of_the_arc():
    """``_arc_sep3`` against the planes of the arc tried one by one: the best of them, and no
    more than the triangle's distance from the wedge."""
    from cdmp.learned.cloud_kernels import _arc_sep3

    g = np.random.default_rng(4)
    t = np.linspace(0, np.pi / 2, 2001)
    for _ in range(200):
        frame = np.linalg.qr(g.normal(size=(3, 3)))[0]
        n1, n2 = frame[0], frame[1]
        gp = g.normal(size=3) * 0.1
        tri = gp + g.normal(size=(3, 3)) * 0.03
        arc = np.cos(t)[:, None] * n1 + np.sin(t)[:, None] * n2
        ref = ((tri - gp) @ arc.T).min(axis=0).max()
        got = _arc_sep3(tri, *gp, n1, n2)
        assert ref - 1e-12 <= got <= ref + 1e-4  # the sampling of the arc

        def wedge_dist(x):  # to {n1 . y <= 0, n2 . y <= 0}
            y = x - gp
            a, b = np.maximum(y @ n1, 0), np.maximum(y @ n2, 0)
            return np.sqrt(a * a + b * b)

        if got > 0:
            assert got <= _brute_min(tri, wedge_dist) + 1e-12


def test_an_end_microns_from_contact_lets_no_colliding_motion_through():
    """An end of the problem a few microns from an obstacle (a grasp): with the mesh layer,
    tiny motions from it toward the obstacle are refused (the spheres are not relieved there,
    its mesh decides, with half its clearance); some of those motions truly collide."""
    from cdmp.learned.observe import check_cover, check_points_normals

    g = np.random.default_rng(8)
    panda = Panda()
    p = make_domain("panda-mixed").sample(33, 1)
    truth = panda.bind(p.obstacles)
    # an end microns from contact: along a direction from the start that collides
    for _ in range(50):
        dv = g.normal(size=7)
        far = p.start + 0.3 * dv / np.linalg.norm(dv)
        if not truth.states_valid(far[None])[0]:
            break
    lo, hi = 0.0, 1.0
    for _ in range(40):
        mid = (lo + hi) / 2
        lo, hi = (
            (mid, hi)
            if truth.states_valid((p.start + mid * (far - p.start))[None])[0]
            else (lo, mid)
        )
    end = p.start + lo * (far - p.start)
    assert truth.states_valid(end[None])[0]
    assert not truth.with_margin(1e-4).states_valid(end[None])[0]  # within 0.1 mm
    pts, pat = check_points_normals(None, p, 0.02)
    c = CloudChecker(pts, panda, 0.001, np.stack([end, p.goal]), check_cover(p, 0.02, pts), pat)
    assert c.mesh_layer
    dv = g.normal(size=(300, 7))
    qb = end + g.uniform(2e-5, 5e-4, (300, 1)) * dv / np.linalg.norm(dv, axis=1, keepdims=True)
    path = end + np.linspace(0, 1, 30)[None, :, None] * (qb - end)[:, None]
    hits = ~truth.states_valid(path.reshape(-1, 7)).reshape(300, 30).all(axis=1)
    assert hits.sum() >= 5  # the test can fail: some of them collide
    cert = c.motions_valid(np.repeat(end[None], 300, axis=0), qb)
    assert not (cert & hits).any(), int((cert & hits).sum())


def test_the_check_accepts_its_own_ends_where_the_mesh_reaches_into_the_points():
    """Problems whose goal grasps between boards (seed 1234, problems 233 and 293 of
    panda-mixed): the hand's mesh certificate there is below 0, and the check must still
    pass the goal it relieves (it refused it before: its bounds with the relieved margin
    fell short of the certificate less the margin), while no motion out of the goal that
    collides is certified."""
    from cdmp.learned.observe import check_cover, check_points_normals

    g = np.random.default_rng(3)
    panda = Panda()
    d = make_domain("panda-mixed")
    for k in (233, 293):
        p = d.sample(1234, k)
        truth = panda.bind(p.obstacles)
        pts, pat = check_points_normals(None, p, 0.02)
        ends = np.stack([p.start, p.goal])
        c = CloudChecker(pts, panda, 0.001, ends, check_cover(p, 0.02, pts), pat)
        s = len(c.margins)
        assert (c._args[8][1, s:] < 0).any()  # the goal's mesh is relieved below 0
        assert c.states_valid(ends).all()
        n = 300
        dv = g.normal(size=(n, 7))
        dv /= np.abs(dv).max(axis=1, keepdims=True)
        qb = p.goal + dv * np.exp(g.uniform(np.log(1e-5), np.log(0.05), n))[:, None]
        qb = np.clip(qb, panda.lower, panda.upper)
        qa = np.repeat(p.goal[None], n, axis=0)
        free = truth.motions_valid(qa, qb)
        assert (~free).sum() >= 5  # the test can fail: some of them collide
        assert not (c.motions_valid(qa, qb) & ~free).any()


def test_a_search_motion_is_refused_at_its_first_colliding_sample_coarse_to_fine():
    """A tree search's motion test visits a motion's samples ends first, then at halving
    strides (most motions a search asks about collide, and a collision is then found in a
    few samples): a motion of 64 steps whose middle alone meets the points is refused at its
    third sample visited, the middle one; the verdicts equal the samples checked in order."""
    from cdmp.learned.cloud_kernels import cloud_motion_resolve_nb

    panda = Panda()
    m = panda.model
    a = np.array([-0.64, -0.3, 0.0, -2.0, 0.0, 1.9, 0.8])
    b = a.copy()
    b[0] += 64 * panda.resolution
    mid = (a + b) / 2
    hand = m.centres_np(mid[None])[0][m.s_link == m.s_link.max()]
    check = CloudChecker(hand, panda, 0.001, np.stack([a, b])).for_search()
    assert check.states_valid(np.stack([a, b])).all()
    assert not check.states_valid(mid[None])[0]
    own, res = check.alone.spheres._args(), check.alone._resolve_args()
    q = np.empty(7)
    code, k = cloud_motion_resolve_nb(a, b, panda.resolution, 0, *check._args, own, res, q)
    assert (code, k) == (1, 2)
    np.testing.assert_allclose(q, mid)
    g = np.random.default_rng(5)  # random motions around it: the same verdicts as in order
    qa = a + g.normal(0, 0.2, (80, 7))
    qb = qa + g.normal(0, 0.3, qa.shape)
    want = [bool(check.states_valid(_states(x, y, panda.resolution)).all()) for x, y in zip(qa, qb)]
    fn = check.motion_fn()
    assert [fn(x, y) for x, y in zip(qa, qb)] == want
    assert 0 < sum(want) < len(want)


def test_the_certificate_stops_at_the_budget_refusing_what_it_left_undecided():
    """A certificate given a budget of advances (the time left over an advance's cost)
    decides the motions it reaches as an unbounded one does, refuses the rest, and does not
    remember them: asked again with time, it decides them as the unbounded one."""
    from cdmp.learned.observe import check_cover, check_points

    g = np.random.default_rng(5)
    panda = LEGACY()
    p = make_domain("panda-mixed").sample(78, 2)
    obs = observe_cloud(p, g, 1024, 128)

    def made():
        return CloudChecker(check_points(obs, p, 0.02), panda, 0.001, cover=check_cover(p, 0.02))

    q = p.start + g.normal(0, 0.3, (400, 7))
    qa = q[made().states_valid(q)][:60]
    qb = qa + g.normal(0, 0.15, qa.shape)
    free = made()
    want = free.motions_valid(qa, qb)
    used = free.advances_used
    assert want.any() and (used >= 0).all() and used.sum() > 40
    bounded = made()
    bounded._advance_s = 1.0
    budget = int(used.sum() // 2)
    bounded.time_left = lambda: float(budget)
    got = bounded.motions_valid(qa, qb)
    left = bounded.advances_used < 0
    assert left.any() and not left.all()
    assert np.maximum(bounded.advances_used, 0).sum() <= budget
    assert (got[~left] == want[~left]).all() and not got[left].any()
    bounded.time_left = lambda: 0.0  # no time: every motion not yet decided is refused
    assert not bounded.motions_valid(qa[left], qb[left]).any()
    bounded.time_left = None  # time again: the undecided were not remembered
    assert (bounded.motions_valid(qa, qb) == want).all()
