"""The MoveIt Panda's collision model: the fitted spheres cover the meshes (so they never call
a mesh collision free), the certificates that skip exact queries are sound, and the checker
as a whole (spheres, then the meshes exactly) agrees with the exact check both ways."""

import numpy as np
import pytest

from cdmp.robots.meshes import MeshCollision, read_mesh
from cdmp.robots.panda.bullet import random_primitives
from cdmp.robots.panda.kinematics import description
from cdmp.robots.panda.robot import Panda
from cdmp.robots.panda.spheres import surface_grid
from cdmp.types import Cuboid, Cylinder, Sphere


@pytest.fixture(scope="module")
def panda():
    return Panda(description="moveit")


def test_fitted_spheres_cover_every_mesh_surface(panda):
    """Every point of every link's mesh surface (on a 1 mm grid) lies in one of its spheres:
    what makes the sphere layer safe by construction."""
    m, d = panda.model, description("moveit")
    for li, geoms in enumerate(d.geometry):
        s = m.s_local[m.s_link == li]
        for g in geoms:
            v, f = read_mesh(g.filename)
            v = v @ g.origin[:3, :3].T + g.origin[:3, 3]
            p = surface_grid(v, f, 0.001)
            gap = (np.linalg.norm(p[:, None] - s[None, :, :3], axis=2) - s[None, :, 3]).min(1)
            assert gap.max() <= 0, f"{d.links[li]}: {gap.max():.4f} m outside its spheres"


def test_exact_check_sees_touching_and_apart():
    d = description("moveit")
    q = np.zeros(7)
    q[3], q[5] = -1.5, 1.5
    mc = MeshCollision(d, [])
    from cdmp.robots.urdf import fk

    hand = fk(d, q[None])[0][d.links.index("panda_hand"), :3, 3]
    mc.set_scene([Sphere(tuple(hand), 0.01)])
    assert mc.env_collides(q)
    mc.set_scene([Sphere(tuple(hand + [0, 0, 0.5]), 0.01), Cuboid((2, 2, 2), (0.1, 0.1, 0.1))])
    assert not mc.env_collides(q)
    assert mc.env_distance(q) > 0.2


def test_checker_agrees_with_the_exact_meshes_both_ways(panda):
    rng = np.random.default_rng(11)
    d = panda.model.description
    missed = extra = hits = 0
    for _ in range(3):
        obs = random_primitives(rng)
        q = rng.uniform(d.lower, d.upper, (120, 7))
        got = panda.bind(obs).states_valid(q)
        truth = MeshCollision(d, obs)
        coll = np.array([truth.collides(x) for x in q])
        hits += coll.sum()
        missed += int((coll & got).sum())
        extra += int((~coll & ~got).sum())
    assert hits > 50  # the sample holds collisions to miss
    assert missed == 0 and extra == 0


def test_distance_tables_never_certify_a_self_collision(panda):
    """Configurations the tables call free of link 5 against link 7, the hand and the
    fingers: the meshes agree; and the tables do certify most (they save exact queries)."""
    m = panda.model
    tables = m.pair_tables
    assert len(tables) == 4
    mc = MeshCollision(m.description, [])
    rng = np.random.default_rng(2)
    q = rng.uniform(m.lower, m.upper, (400, 7))
    from cdmp.robots.urdf import fk

    frames = fk(m.description, q)
    certified = 0
    for n in range(len(q)):
        mc.place(frames[n])
        for (a, b), t in tables.items():
            if t.certainly_free(q[n]):
                certified += 1
                assert not mc.links_touch(a, b), (m.description.links[a], m.description.links[b])
    assert certified > 0.7 * 4 * len(q)


def test_motion_checks_agree_with_dense_exact_states(panda):
    """Sampled (the search's check): exactly the exact verdicts at its states. Certified: never
    free where exact states 10x finer collide, and free where those are (these motions)."""
    rng = np.random.default_rng(5)
    obs = random_primitives(rng)
    c = panda.bind(obs)
    truth = MeshCollision(panda.model.description, obs)
    qa = rng.uniform(panda.lower, panda.upper, (30, 7))
    qb = np.clip(qa + rng.normal(0, 0.3, qa.shape), panda.lower, panda.upper)
    sampled = c.for_search().motions_valid(qa, qb)
    got = c.motions_valid(qa, qb)
    for i in range(len(qa)):
        for step, verdict in ((panda.resolution, sampled[i]), (panda.resolution / 10, got[i])):
            n = int(np.ceil(np.abs(qb[i] - qa[i]).max() / step)) + 1
            s = np.linspace(0, 1, n)[:, None]
            dense = (1 - s) * qa[i] + s * qb[i]
            assert verdict == (not any(truth.collides(x) for x in dense))
    assert 0 < got.sum() < len(got)


def test_the_robot_alone_certifies_its_own_motions_without_samples_and_agrees_with_dense_states(
    panda,
):
    """With no obstacles (the robot's own check beside an observed one) motions go to the
    certified march alone, with no sampled pass first: the verdicts still match exact states
    10x finer than the samples, self-colliding motions included."""
    rng = np.random.default_rng(11)
    c = panda.bind([])
    truth = MeshCollision(panda.model.description, [])
    qa = rng.uniform(panda.lower, panda.upper, (40, 7))
    qb = np.clip(qa + rng.normal(0, 0.5, qa.shape), panda.lower, panda.upper)
    got = c.motions_valid(qa, qb)
    for i in range(len(qa)):
        n = int(np.ceil(np.abs(qb[i] - qa[i]).max() / (panda.resolution / 10))) + 1
        s = np.linspace(0, 1, n)[:, None]
        assert got[i] == (not any(truth.collides(x) for x in (1 - s) * qa[i] + s * qb[i])), i
    assert 0 < got.sum() < len(got)  # both kinds of motion were asked


def test_a_free_motion_whose_march_lands_where_a_distance_table_runs_out_is_certified(panda):
    """Found on a held-out problem (panda-mixed, seed 1224, problem 235: a cascade plan's last
    motion): with this cylinder in the scene the certified march landed where the link 5 /
    wrist table's certificate ends, to a rounding, and a step of 3e-17 made the free motion
    "colliding". There the pair is now left to the spheres and the exact distance."""
    qa = np.array([-0.29195523262023926, 1.3375309705734253, 2.361239194869995,
                   -1.5441062450408936, -1.6569889783859253, 0.6207940578460693,
                   -1.1301677227020264])  # fmt: skip
    qb = np.array([-0.5141019122406391, 1.7185204259493891, 2.629748925017452,
                   -1.558144276740196, -1.69679384313624, 0.49078605047557833,
                   -1.0331447442728021])  # fmt: skip
    cyl = Cylinder((0.6720284794897677, 0.42779172879921623, 0.21230307953545027),
                   0.05292339478308351, 0.34165079592136716)  # fmt: skip
    truth = MeshCollision(panda.model.description, [cyl])
    s = np.linspace(0, 1, 401)[:, None]
    assert not any(truth.collides(q) for q in (1 - s) * qa + s * qb)
    for obstacles in ([], [cyl]):
        assert panda.bind(obstacles).motions_valid(qa[None], qb[None])[0]


def test_a_graze_is_certified_when_free_and_refused_when_it_touches(panda):
    """The hand sweeps past a ball whose surface is put 0.5 mm from the meshes' closest pass
    (measured exactly at 801 states), then 0.5 mm into it: the certificate's exact steps,
    with the speed taken where the arm stands and the certificates kept from step to step,
    pass the first motion and refuse the second."""
    m = panda.model
    qa = np.array([0.0, 0.3, 0.0, -1.2, 0.0, 1.6, 0.785])
    qb = qa.copy()
    qb[0] += 0.6  # the base turns: the hand sweeps a wide arc
    from cdmp.robots.urdf import fk

    hand = fk(m.description, (0.5 * (qa + qb))[None])[0][m.description.links.index("panda_hand")]
    out = hand[:3, 3] - np.array([0.0, 0.0, hand[2, 3]])
    centre = hand[:3, 3] + 0.15 * out / np.linalg.norm(out)  # outward from the base's axis
    s = np.linspace(0, 1, 801)[:, None]
    dense = (1 - s) * qa + s * qb
    r0 = 0.02
    truth = MeshCollision(m.description, [Sphere(tuple(centre), r0)])
    closest = min(truth.env_distance(q) for q in dense)
    assert 0.01 < closest < 0.2
    for gap, free in ((0.0005, True), (-0.0005, False)):
        ball = Sphere(tuple(centre), r0 + closest - gap)
        c = panda.bind([ball])
        assert c.states_valid(np.stack([qa, qb])).all()
        assert c.motions_valid(qa[None], qb[None])[0] == free


def test_a_checkpoint_or_dataset_of_another_robot_model_is_refused(tmp_path, panda_tiny_data):
    """The bundled Panda checkpoints were made with MoveIt's model: planning problems of the
    legacy model with them is an input error naming both models, not a silent mismatch; so
    is training on a dataset whose recorded model is not its robot's."""
    import json
    import shutil

    from cdmp.cli import main
    from cdmp.data.dataset import ExpertDataset
    from cdmp.io import InputError, save_problems
    from cdmp.robots.panda.kinematics import NEUTRAL
    from cdmp.types import Problem, ProblemSet

    f = tmp_path / "p.json"
    q = NEUTRAL.copy()
    save_problems(f, ProblemSet("panda", {"description": "legacy"}, [Problem("a", [], q, q)]))
    assert main(["bench", "--problems", str(f), "--planner", "cascade"]) == 2
    d = tmp_path / "data"
    shutil.copytree(panda_tiny_data, d)
    ExpertDataset(d).check_robot_model()  # as made
    man = json.loads((d / "manifest.json").read_text())
    man["robot_model"] = Panda(description="legacy").model_id
    (d / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(InputError, match="robot model"):
        ExpertDataset(d).check_robot_model()


def test_the_arm_s_exact_part_is_made_once_and_a_robot_still_pickles():
    """The exact check's FCL part of the arm is made once per description and shared by
    every scene's check; it stays behind when the robot is pickled (for a worker: FCL's
    objects do not pickle), and a worker's copy makes its own."""
    import pickle

    from cdmp.robots.panda.robot import Panda

    panda = Panda()
    a, b = panda.bind([]), panda.bind([])
    assert a.mesh.parts is b.mesh.parts  # shared, not rebuilt
    copy = pickle.loads(pickle.dumps(panda))
    assert "_mesh_collision_robot" not in copy.model.description.__dict__
    q = (panda.lower + panda.upper) / 2
    assert copy.bind([]).states_valid(q[None])[0] == a.states_valid(q[None])[0]
