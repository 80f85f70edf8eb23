from dataclasses import replace

import numpy as np
import pytest
import torch

from cdmp.geometry.shapes3d import Scene3D
from cdmp.robots import make_robot
from cdmp.robots.panda.agreement import compare
from cdmp.robots.panda.bullet import MeshChecker, random_primitives
from cdmp.robots.panda.collision import SphereModel
from cdmp.robots.panda.ik import grasp_pose, solve
from cdmp.robots.panda.kinematics import LINKS, LOWER, NEUTRAL, UPPER, TorchFK, fk_numpy


@pytest.fixture(scope="module")
def panda():
    """The sphere layer's kernels, tested on the Panda whose geometry they are (the legacy
    one); MoveIt's exact layers on top of them: tests/robots/test_meshes.py."""
    return make_robot("panda", {"description": "legacy"})


def test_fk_matches_pybullet():
    rng = np.random.default_rng(0)
    q = rng.uniform(LOWER, UPPER, (40, 7))
    f = fk_numpy(q)
    mc = MeshChecker()
    pb = mc.pb
    index = {v: k for k, v in mc.link_of.items()}
    worst = 0.0
    for n in range(len(q)):
        mc.set_config(q[n])
        for li in range(1, len(LINKS)):
            st = pb.getLinkState(mc.robot, index[li], computeForwardKinematics=True)
            rot = np.array(pb.getMatrixFromQuaternion(st[5])).reshape(3, 3)
            worst = max(worst, np.abs(np.array(st[4]) - f[n, li, :3, 3]).max())
            worst = max(worst, np.abs(rot - f[n, li, :3, :3]).max())
    mc.close()
    assert worst <= 1e-5


def test_torch_fk_equals_numpy():
    q = np.random.default_rng(1).uniform(LOWER, UPPER, (16, 7))
    np.testing.assert_allclose(TorchFK()(torch.as_tensor(q)).numpy(), fk_numpy(q), atol=1e-12)


def test_fast_validity_equals_reference(panda):
    rng = np.random.default_rng(2)
    for _ in range(3):
        checker = panda.bind(random_primitives(rng, 20))
        q = rng.uniform(LOWER - 0.05, UPPER + 0.05, (3000, 7))
        fast = checker.states_valid(q)
        ref = panda.model.states_valid_np(checker.scene, q)
        assert 0.05 < fast.mean() < 0.95
        np.testing.assert_array_equal(fast, ref)


def _motions(rng, checker, n=400):
    q = rng.uniform(LOWER, UPPER, (4000, 7))
    qa = q[checker.states_valid(q)][:n]
    qb = np.clip(qa + rng.uniform(-0.4, 0.4, qa.shape), LOWER, UPPER)
    qb[:, 0] = qa[:, 0] + 0.4  # every motion spans several resolution steps
    return qa, qb


def _dense(panda, checker, qa, qb, step):
    """Reference: the motions sampled every ``step`` rad with the numpy model."""
    n = int(np.ceil(np.abs(qb - qa).max() / step)) + 1
    s = np.linspace(0, 1, n)
    pts = ((1 - s)[None, :, None] * qa[:, None] + s[None, :, None] * qb[:, None]).reshape(-1, 7)
    return panda.model.states_valid_np(checker.scene, pts).reshape(len(qa), n).all(axis=1)


def test_sampled_motions_are_checked_between_states(panda):
    rng = np.random.default_rng(3)
    checker = panda.bind(random_primitives(rng, 20)).for_search()
    qa, qb = _motions(rng, checker)
    got = checker.motions_valid(qa, qb)
    dense = _dense(panda, checker, qa, qb, panda.resolution / 4)
    assert not got.all() and got.any()
    assert (got & ~dense).mean() < 0.01  # a finer check rarely finds what the fixed one missed
    assert not (dense & ~got).any()  # and never the reverse


def test_sphere_reach_bounds_how_far_a_centre_moves(panda):
    rng = np.random.default_rng(7)
    m = panda.model
    q = rng.uniform(LOWER, UPPER, (500, 7))
    dq = rng.normal(0, 1, q.shape) * 1e-4
    moved = np.linalg.norm(m.centres_np(q + dq) - m.centres_np(q), axis=2)  # (500, S)
    bound = np.abs(dq) @ m.reach.T
    assert (moved <= bound * (1 + 1e-6) + 1e-15).all()
    assert (moved / np.maximum(bound, 1e-30)).max() > 0.9  # and it is not loose everywhere


def test_certified_motions_never_pass_a_collision(panda):
    rng = np.random.default_rng(3)
    checker = panda.bind(random_primitives(rng, 20))
    qa, qb = _motions(rng, checker)
    got = checker.motions_valid(qa, qb)
    # the reference: the sampled kernel (equal to the numpy model state by state, above)
    dense = replace(checker, certified=False, resolution=panda.resolution / 40)
    dense = dense.motions_valid(qa, qb)
    assert not got.all() and got.any()
    assert not (got & ~dense).any()  # never free where a 40x finer sampling collides
    assert (dense & ~got).mean() < 0.03  # and few free motions refused


def test_the_speed_taken_where_the_arm_stands_steps_farther_and_certifies_nothing_colliding(panda):
    """The certificate steps by the lesser of two speed bounds (:mod:`cdmp.robots.panda.speeds`).
    Against the reach bound alone (the local bound made useless by an enormous growth rate:
    the code before), from the same states: every step is at least as long and most are
    longer; the same motions are certified, and none of them collides when sampled 40x
    finer."""
    from cdmp.robots.panda.collision import certified_flags_nb, certified_reach_nb

    rng = np.random.default_rng(5)
    checker = panda.bind(random_primitives(rng, 20))
    qa, qb = _motions(rng, checker)
    args = list(checker._certified_args())
    chain, below, below_r = args[-2]
    slow = list(args)
    slow[-2] = (chain, np.full_like(below, 1e30), np.full_like(below_r, 1e30))
    s0 = np.zeros(len(qa))
    both = certified_reach_nb(qa, qb, s0, *args, False) >= 1.0
    reach_only = certified_reach_nb(qa, qb, s0, *slow, False) >= 1.0
    dense = replace(checker, certified=False, resolution=panda.resolution / 40)
    dense = dense.motions_valid(qa, qb)
    assert both.any() and not (both & ~dense).any()
    assert not (reach_only & ~both).any()
    m, sc = panda.model, checker.scene
    prs, start = checker._pairs()
    scene = (sc.cuboids, sc.cylinders, sc.spheres, sc.balls)
    flags = (np.zeros((len(m.origin), max(sc.n_obstacles, 1)), dtype=bool),
             np.zeros(max(len(start) - 1, 1), dtype=bool))  # fmt: skip
    frames = np.empty((len(m.origin), 3, 4))
    steps = []
    for a, b in zip(qa, qb):
        dq = b - a
        pair = []
        for growth in (args[-2], slow[-2]):
            pair.append(certified_flags_nb(a, dq, 1.0, m.kinematics(), m.s_link, m.s_local,
                                           m.link_ball, prs, start, scene, 0.0, m.reach,
                                           growth, m.no_tables, 0.0, *flags, frames,
                                           np.empty((2, len(m.origin)))))  # fmt: skip
        steps.append(pair)
    steps = np.array(steps)  # (N, 2): the local bound's step, the reach bound's
    moving = steps[:, 1] > 0
    assert (steps[moving, 0] >= steps[moving, 1]).all()
    assert (steps[moving, 0] > steps[moving, 1]).mean() > 0.5
    assert np.median(steps[moving, 0] / steps[moving, 1]) > 1.3  # 1.84 when written


def test_certified_motion_catches_a_graze_between_samples(panda):
    """A small ball placed where a gripper sphere passes between two sampled states: the
    sampled check misses it, the certified one does not."""
    m = panda.model
    qa = np.array([0.0, 0.3, 0.0, -1.2, 0.0, 1.6, 0.785])  # the arm reaching out
    qb = qa.copy()
    qb[0] += 0.6  # the base turns: the hand sweeps a wide arc
    steps = int(np.ceil(0.6 / panda.resolution))
    mid = (0.5 + steps // 2) / steps  # halfway between two sampled states
    w = m.centres_np((qa + mid * (qb - qa))[None])[0]
    k = int(np.argmax(np.linalg.norm(w[:, :2], axis=1) + m.s_local[:, 3]))  # the outermost
    c = w[k]
    out = c - np.array([0.0, 0.0, c[2]])
    out /= np.linalg.norm(out)  # radially outward from the base's axis
    ball = 0.004
    centre = c + out * (m.s_local[k, 3] + ball - 0.0002)  # 0.2 mm into the sphere's path
    from cdmp.types import Sphere

    checker = panda.bind([Sphere(tuple(centre), ball)])
    assert checker.states_valid(np.stack([qa, qb])).all()
    assert checker.for_search().motions_valid(qa[None], qb[None])[0]  # the samples miss it
    assert not checker.motions_valid(qa[None], qb[None])[0]
    hit = _dense(panda, checker, qa[None], qb[None], 1e-4)
    assert not hit[0]  # and it is a real collision


def test_collision_cost_gradcheck():
    rng = np.random.default_rng(4)
    scene = Scene3D.from_obstacles(random_primitives(rng, 20))
    sm = SphereModel().double()
    q = torch.tensor(rng.uniform(LOWER, UPPER, (64, 7)))
    with torch.no_grad():
        hit = sm.cost(scene, q) > 0
    assert hit.sum() >= 2  # the check below must see penetrations, not only zeros
    q = torch.cat([q[hit][:2], q[~hit][:1]]).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: sm.cost(scene, x, 0.01), (q,), eps=1e-6, atol=1e-5)


def test_sphere_model_never_calls_a_mesh_collision_free():
    out = compare(600, 6, seed=5)
    assert out["env_hits"] > 30 and out["self_hits"] > 5
    assert out["env_missed"] == 0 and out["self_missed"] == 0


def test_ik_reaches_its_target(panda):
    rng = np.random.default_rng(6)
    target = grasp_pose(NEUTRAL[None] + rng.normal(0, 0.3, (1, 7)))[0]
    q = solve(target, rng, seeds=16)
    assert len(q)
    got = grasp_pose(q)
    assert np.abs(got[:, :3, 3] - target[:3, 3]).max() < 1e-3
    assert np.all((q >= LOWER) & (q <= UPPER))


def test_ik_kernel_matches_the_numpy_reference():
    rng = np.random.default_rng(9)
    n_found = 0
    for _ in range(6):
        target = grasp_pose(rng.uniform(LOWER, UPPER, (1, 7)))[0]
        s = int(rng.integers(1 << 30))
        fast = solve(target, np.random.default_rng(s), seeds=24)
        ref = solve(target, np.random.default_rng(s), seeds=24, reference=True)
        assert fast.shape == ref.shape
        if len(ref):
            assert np.abs(fast - ref).max() < 1e-6
        n_found += len(ref)
    assert n_found > 0
