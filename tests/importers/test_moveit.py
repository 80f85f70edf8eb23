import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cdmp.geometry.shapes3d import quat_to_matrix
from cdmp.importers.moveit import import_moveit
from cdmp.io import InputError, load_problems
from cdmp.types import Cuboid, Cylinder, Sphere

SCENE = """
name: bookshelf_0001
world:
  collision_objects:
    - id: shelf
      header: {frame_id: panda_link0}
      pose:
        position: [0.6, 0.0, 0.0]
        orientation: [0, 0, 0.7071068, 0.7071068]
      primitives:
        - type: box
          dimensions: [0.8, 0.3, 0.02]
        - type: cylinder
          dimensions: [0.4, 0.05]
      primitive_poses:
        - position: [0.0, 0.0, 0.4]
          orientation: [0, 0, 0, 1]
        - position: {x: 0.2, y: 0.0, z: 0.2}
          orientation: {x: 0, y: 0, z: 0, w: 1}
    - id: ball
      primitives:
        - type: sphere
          dimensions: [0.05]
      primitive_poses:
        - position: [0.4, 0.4, 0.5]
          orientation: [0, 0, 0, 1]
"""
REQUEST = """
start_state:
  joint_state:
    name: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5,
           panda_joint6, panda_joint7, panda_finger_joint1]
    position: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.04]
goal_constraints:
  - joint_constraints:
      - {joint_name: panda_joint1, position: 0.5}
      - {joint_name: panda_joint2, position: -0.5}
      - {joint_name: panda_joint3, position: 0.1}
      - {joint_name: panda_joint4, position: -2.0}
      - {joint_name: panda_joint5, position: 0.2}
      - {joint_name: panda_joint6, position: 1.8}
      - {joint_name: panda_joint7, position: 0.6}
"""


def write(d, scene=SCENE, request=REQUEST, n="0001"):
    (d / f"scene{n}.yaml").write_text(scene)
    (d / f"request{n}.yaml").write_text(request)


def test_reads_a_hand_written_pair(tmp_path):
    write(tmp_path)
    ps = import_moveit(tmp_path)
    assert ps.robot == "panda" and len(ps) == 1
    p = ps.problems[0]
    np.testing.assert_allclose(p.start, [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    np.testing.assert_allclose(p.goal, [0.5, -0.5, 0.1, -2.0, 0.2, 1.8, 0.6])
    box, cyl, ball = p.obstacles
    assert isinstance(box, Cuboid) and isinstance(cyl, Cylinder) and isinstance(ball, Sphere)
    # the object pose turns its primitives by 90 degrees about z: [x, y, z, w] read right
    np.testing.assert_allclose(box.center, [0.6, 0.0, 0.4], atol=1e-9)
    np.testing.assert_allclose(quat_to_matrix(box.quaternion)[:, 0], [0, 1, 0], atol=1e-6)
    np.testing.assert_allclose(cyl.center, [0.6, 0.2, 0.2], atol=1e-6)
    assert cyl.height == pytest.approx(0.4) and cyl.radius == pytest.approx(0.05)
    assert ball.radius == pytest.approx(0.05)


@pytest.mark.parametrize(
    "scene,request_,field",
    [
        (SCENE.replace("type: sphere", "type: cone"), REQUEST, "primitives[0].type"),
        (SCENE.replace("dimensions: [0.05]", "dimensions: [0.05, 2]"), REQUEST, "dimensions"),
        (
            SCENE,
            REQUEST.replace("panda_joint7, panda_finger_joint1", "panda_finger_joint1"),
            "joint_state",
        ),
        (
            SCENE,
            REQUEST.split("goal_constraints")[0]
            + "goal_constraints:\n  - position_constraints: [{}]\n",
            "joint_constraints",
        ),
        (SCENE + "\n  : bad", REQUEST, ""),
    ],
)
def test_clear_errors(tmp_path, scene, request_, field):
    write(tmp_path, scene, request_)
    with pytest.raises(InputError) as e:
        import_moveit(tmp_path)
    assert field in str(e.value) and ".yaml" in str(e.value)


@pytest.mark.ompl
def test_cli_import_then_bench(tmp_path):
    (tmp_path / "in").mkdir()
    write(tmp_path / "in")
    out = tmp_path / "p.json"
    cli = [sys.executable, "-m", "cdmp.cli"]
    r = subprocess.run(
        [*cli, "import", "moveit", str(tmp_path / "in"), "--out", str(out)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert len(load_problems(out)) == 1
    res = tmp_path / "r.json"
    r = subprocess.run(
        [*cli, "bench", "--problems", str(out), "--planner", "rrt-connect", "--out", str(res)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert json.loads(res.read_text())["planners"]["rrt-connect"]["success_rate"] == 1.0
    bad = tmp_path / "bad"
    bad.mkdir()
    write(bad, SCENE.replace("type: sphere", "type: mesh"))
    r = subprocess.run(
        [*cli, "import", "moveit", str(bad), "--out", str(tmp_path / "x.json")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr and "scene0001.yaml" in r.stderr
    assert not (tmp_path / "x.json").exists()


MBM = Path(__file__).resolve().parents[2].parent / "shared" / "mbm"


@pytest.mark.skipif(not MBM.is_dir(), reason="MotionBenchMaker's problems are in ../shared/mbm")
@pytest.mark.parametrize("family", ["bookshelf_small_panda", "box_panda", "table_pick_panda"])
def test_motionbenchmaker_problems_are_accepted_and_solved(family, tmp_path):
    """A few of each shared MotionBenchMaker family: imported with MoveIt's description,
    every start and goal valid under it (their grasps end within 1 cm of an object), and
    RRT-Connect solves them under the same model (scored by the success definition)."""
    from cdmp.evaluation.bench import run_planner
    from cdmp.io import invalid_endpoints
    from cdmp.planners import PlannerOptions, make_planner
    from cdmp.robots import make_robot

    src = tmp_path / family
    src.mkdir()
    for k in (1, 2, 3):
        for kind in ("scene", "request"):
            f = MBM / family / f"{kind}{k:04d}.yaml"
            (src / f.name).write_text(f.read_text())
    ps = import_moveit(src, family)
    assert ps.robot_params == {"description": "moveit"}
    robot = make_robot(ps.robot, ps.robot_params)
    assert invalid_endpoints(ps, robot) == {}
    rows, _ = run_planner(make_planner("rrt-connect", PlannerOptions(time_limit=5.0)), ps)
    assert all(r["success"] for r in rows), [r.get("reason") for r in rows]


@pytest.mark.skipif(not MBM.is_dir(), reason="MotionBenchMaker's problems are in ../shared/mbm")
def test_a_motion_that_grazes_a_shelf_between_samples_is_refused(tmp_path):
    """Found by re-checking RRT-Connect's plans on bookshelf_small problem 13: a 0.034 rad
    motion whose hand meets the shelf over less than 0.002 rad of it. Certified: refused; the
    meshes say it collides."""
    from cdmp.robots import make_robot
    from cdmp.robots.meshes import MeshCollision

    for kind in ("scene", "request"):
        f = MBM / "bookshelf_small_panda" / f"{kind}0013.yaml"
        (tmp_path / f.name).write_text(f.read_text())
    (p,) = import_moveit(tmp_path, "b").problems
    robot = make_robot("panda", {"description": "moveit"})
    qa = np.array([-2.8048508685445745, -0.39417908407514063, -2.546861145455924,
                   -2.370769390247461, 2.523242079928839, 2.0408773598515912,
                   0.8392956786653847])  # fmt: skip
    qb = np.array([-2.8336065218656463, -0.4262771705209314, -2.540555972735427,
                   -2.3640278279101947, 2.5472240363256726, 2.0357412773445502,
                   0.8051487911003701])  # fmt: skip
    checker = robot.bind(p.obstacles)
    assert checker.states_valid(np.stack([qa, qb])).all()
    assert not checker.motions_valid(qa[None], qb[None])[0]
    truth = MeshCollision(robot.model.description, p.obstacles)
    s = np.linspace(0, 1, 401)[:, None]
    assert any(truth.collides(q) for q in (1 - s) * qa + s * qb)
