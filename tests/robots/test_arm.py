"""Another arm from its URDF (``robot: "arm"``, ``--robot-urdf``): primitives as polyhedra
that hold them, fitted spheres that cover its geometry, self pairs without an SRDF, the
checker against the exact meshes both ways, problem files that name the arm, and the CLI
planning for it."""

import json
import os

import numpy as np
import pytest

from cdmp.io import InputError, invalid_endpoints, load_problems
from cdmp.robots import make_robot
from cdmp.robots.arm import Arm
from cdmp.robots.description import ArmFiles, arm_description, default_pairs
from cdmp.robots.fitting import surface_grid
from cdmp.robots.meshes import geometry_triangles
from cdmp.robots.panda.agreement import compare
from cdmp.robots.urdf import Geometry, load_arm

# three joints; link 3's bar reaches back over joint 2, so at rest it touches link 1 (a pair
# an SRDF would disable): without one, cdmp leaves it unchecked as MoveIt's assistant does
TRI = """<robot name="tri">
 <link name="base"><collision><origin xyz="0 0 0.05"/><geometry><box size="0.2 0.2 0.1"/></geometry></collision></link>
 <link name="l1"><collision><origin xyz="0 0 0.15"/><geometry><cylinder radius="0.04" length="0.3"/></geometry></collision></link>
 <link name="l2"><collision><origin xyz="0.15 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.035" length="0.3"/></geometry></collision></link>
 <link name="l3"><collision><origin xyz="0.05 0 0"/><geometry><box size="0.7 0.05 0.05"/></geometry></collision>
  <collision><origin xyz="0.42 0 0"/><geometry><sphere radius="0.04"/></geometry></collision></link>
 <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/>
  <axis xyz="0 0 1"/><limit lower="-2.5" upper="2.5" velocity="2"/></joint>
 <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.3"/>
  <axis xyz="0 1 0"/><limit lower="-2.5" upper="2.5" velocity="2"/></joint>
 <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/><origin xyz="0.3 0 0"/>
  <axis xyz="0 1 0"/><limit lower="-2.5" upper="2.5" velocity="2"/></joint>
</robot>"""


@pytest.fixture(scope="module")
def tri(tmp_path_factory):
    """The three-joint arm's URDF, with the cache in a folder of its own."""
    d = tmp_path_factory.mktemp("tri")
    old = os.environ.get("CDMP_CACHE")
    os.environ["CDMP_CACHE"] = str(d / "cache")
    (d / "tri.urdf").write_text(TRI)
    yield d / "tri.urdf"
    if old is None:
        os.environ.pop("CDMP_CACHE", None)
    else:
        os.environ["CDMP_CACHE"] = old


@pytest.mark.parametrize(
    "g",
    [
        Geometry("box", np.eye(4), size=(0.2, 0.1, 0.05)),
        Geometry("cylinder", np.eye(4), radius=0.04, length=0.3),
        Geometry("sphere", np.eye(4), radius=0.05),
    ],
)
def test_a_primitive_as_triangles_holds_the_primitive(g):
    """Every point of the primitive's surface lies inside its polyhedron (convex: every face
    plane has it behind), and the polyhedron is not much larger."""
    from scipy.spatial import ConvexHull

    v, f = geometry_triangles(g)
    assert f.min() >= 0 and f.max() < len(v)
    rng = np.random.default_rng(0)
    u = rng.normal(size=(4000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    if g.kind == "box":
        h = np.asarray(g.size) / 2
        p = u / np.abs(u / h).max(axis=1, keepdims=True)  # onto the box's surface
        loose = float((np.abs(v).max(0) - h).max())
    elif g.kind == "cylinder":
        a = rng.uniform(0, 2 * np.pi, 4000)
        z = rng.uniform(-g.length / 2, g.length / 2, 4000)
        p = np.c_[g.radius * np.cos(a), g.radius * np.sin(a), z]
        loose = np.linalg.norm(v[:, :2], axis=1).max() - g.radius
    else:
        p = g.radius * u
        loose = np.linalg.norm(v, axis=1).max() - g.radius
    hull = ConvexHull(v)
    assert (p @ hull.equations[:, :3].T + hull.equations[:, 3]).max() <= 1e-12
    assert loose <= 0.05 * max(g.radius, max(g.size))


def test_fitted_spheres_cover_the_arm_and_pairs_follow_the_default_rule(tri):
    """Every point of every link's surface (1 mm grid) lies in one of its spheres; without an
    SRDF the pair that touches at rest (link 1, link 3) is not checked, the others are; an
    SRDF's disabled pair is not checked either."""
    arm = Arm(ArmFiles(str(tri)))
    m, d = arm.model, arm.model.description
    assert arm.dof == 3 and d.links == ("base", "l1", "l2", "l3")
    for li, geoms in enumerate(d.geometry):
        s = m.s_local[m.s_link == li]
        for g in geoms:
            v, f = geometry_triangles(g)
            p = surface_grid(v @ g.origin[:3, :3].T + g.origin[:3, 3], f, 0.001)
            gap = (np.linalg.norm(p[:, None] - s[None, :, :3], axis=2) - s[None, :, 3]).min(1)
            assert gap.max() <= 0, f"{d.links[li]}: {gap.max():.4f} m outside its spheres"
    assert load_arm(tri).self_pairs == ((0, 2), (0, 3), (1, 3))
    assert d.self_pairs == ((0, 2), (0, 3))
    assert default_pairs(load_arm(tri)) == [(0, 2), (0, 3)]  # the cache holds the same
    srdf = tri.parent / "tri.srdf"
    srdf.write_text('<robot name="tri"><disable_collisions link1="base" link2="l3" '
                    'reason="Never"/></robot>')  # fmt: skip
    with_srdf = arm_description(ArmFiles(str(tri), str(srdf)))
    assert with_srdf.self_pairs == ((0, 2), (1, 3))


@pytest.mark.parametrize("near", [0.0, 0.02])
def test_the_arm_checker_agrees_with_the_exact_check_both_ways(tri, near):
    """Configurations uniform in the limits, and near contact: no collision of the scene or
    of the arm with itself is called free; free ones called colliding are few (the
    polyhedra hold the primitives a little loosely)."""
    c = compare(600, 3, seed=3, near=near, which=ArmFiles(str(tri)))
    assert c["env_hits"] >= 20 and c["self_hits"] + c["env_hits"] < c["configs"]
    assert c["env_missed"] == 0 and c["self_missed"] == 0
    free_env, free_self = c["configs"] - c["env_hits"], c["configs"] - c["self_hits"]
    assert c["env_extra"] <= 0.03 * free_env and c["self_extra"] <= 0.03 * free_self


def test_a_problem_file_names_its_arm(tri, tmp_path):
    """``robot_params.urdf`` relative to the problem file; the joints' number from the URDF;
    errors name the field."""
    row = {"id": "p", "obstacles": [], "start": [0, 0, 0], "goal": [1, 0.5, 0]}
    doc = {"format": "cdmp.problems/v1", "robot": "arm",
           "robot_params": {"urdf": os.path.relpath(tri, tmp_path)}, "problems": [row]}  # fmt: skip
    f = tmp_path / "p.json"
    f.write_text(json.dumps(doc))
    ps = load_problems(f)
    assert ps.robot_params["urdf"] == str(tri.resolve())
    f.write_text(json.dumps(doc | {"problems": [dict(row, start=[0, 0], goal=[0, 0])]}))
    ps = load_problems(f)  # the joints' number is the URDF's: known once the arm is built
    with pytest.raises(InputError) as e:
        invalid_endpoints(ps, make_robot(ps.robot, ps.robot_params), f)
    assert e.value.field == "start" and "has 2 joint values; the arm has 3" in str(e.value)
    for change, field in (
        ({"robot_params": {}}, "robot_params.urdf"),
        ({"robot_params": {"urdf": "nowhere.urdf"}}, "robot_params.urdf"),
        ({"robot_params": {"urdf": str(tri), "srdf": 3}}, "robot_params.srdf"),
    ):
        f.write_text(json.dumps(doc | change))
        with pytest.raises(InputError) as e:
            load_problems(f)
        assert e.value.field == field


def test_the_cli_plans_for_another_arm(tri, tmp_path, capsys):
    """``cdmp problems --domain arm --robot-urdf``, then rrt-connect plans every problem (the
    bench checks each against the truth); a learned planner refuses the arm it was not
    trained for; a Panda problem's seven joints do not fit three."""
    from cdmp.cli import main

    probs, res = tmp_path / "tri.json", tmp_path / "res.json"
    assert main(["problems", "--domain", "arm", "--robot-urdf", str(tri), "--num", "3",
                 "--seed", "5", "--out", str(probs)]) == 0  # fmt: skip
    ps = load_problems(probs)
    assert ps.robot == "arm" and len(ps.problems[0].start) == 3
    assert main(["bench", "--problems", str(probs), "--planner", "rrt-connect",
                 "--out", str(res)]) == 0  # fmt: skip
    rows = json.loads(res.read_text())["planners"]["rrt-connect"]["per_problem"]
    assert sum(r["success"] for r in rows) >= 2
    assert main(["plan", "--problems", str(probs), "--planner", "cascade",
                 "--out", str(tmp_path / "x.json")]) == 2  # fmt: skip
    assert "no bundled cascade checkpoint for robot 'arm'" in capsys.readouterr().err
    panda = tmp_path / "panda.json"
    panda.write_text(json.dumps({"format": "cdmp.problems/v1", "robot": "panda", "problems": [
        {"id": "a", "start": [0] * 7, "goal": [0.1] * 7}]}))  # fmt: skip
    assert main(["check", str(panda), "--robot-urdf", str(tri)]) == 2
    assert "has 7 joint values" in capsys.readouterr().err


def test_xarm6_from_pybullet_data_matches_pybullet():
    """A real description with package:// meshes and six joints: the reader's frames are
    pybullet's."""
    import pybullet as pb
    import pybullet_data

    from cdmp.robots.urdf import fk

    f = os.path.join(pybullet_data.getDataPath(), "xarm", "xarm6_robot.urdf")
    d = load_arm(f)
    assert d.dof == 6 and all(g.kind == "mesh" for gs in d.geometry[1:] for g in gs)
    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(f, useFixedBase=True, physicsClientId=cid)
        info = [pb.getJointInfo(body, i, physicsClientId=cid)
                for i in range(pb.getNumJoints(body, physicsClientId=cid))]  # fmt: skip
        joints = {i[1].decode(): i[0] for i in info}
        links = {i[12].decode(): i[0] for i in info}
        q = np.random.default_rng(2).uniform(d.lower, d.upper, (4, 6))
        ref = fk(d, q)
        for n in range(len(q)):
            for k, j in enumerate(d.joints):
                pb.resetJointState(body, joints[j], q[n, k], physicsClientId=cid)
            for li, name in enumerate(d.links):
                if name in links:
                    st = pb.getLinkState(body, links[name], computeForwardKinematics=True,
                                         physicsClientId=cid)  # fmt: skip
                    np.testing.assert_allclose(ref[n, li, :3, 3], st[4], atol=1e-6)
    finally:
        pb.disconnect(cid)


def test_an_arm_with_no_free_problem_to_offer_is_told_so(tri):
    """Scenes that bury the arm: the generator gives up after its scenes, saying why."""
    from cdmp.scenes.arm import ArmSceneConfig, sample_problem

    cfg = ArmSceneConfig(obstacles=3, size=(3.0, 4.0), tries=2, scenes=3)
    with pytest.raises(ValueError, match="no solvable problem"):
        sample_problem(Arm(ArmFiles(str(tri))), cfg, np.random.default_rng(0), "p")
