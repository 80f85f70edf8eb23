"""Robots from their description: the URDF/SRDF reader, its forward kinematics (numpy,
numba, torch) against each other and pybullet, and clear errors on bad files."""

import numpy as np
import pytest
import torch

from cdmp.io import InputError
from cdmp.robots.panda.kinematics import (
    Chain,
    TorchFK,
    asset_dir,
    chain_of,
    description,
    link_frames_nb,
)
from cdmp.robots.urdf import PRISMATIC, REVOLUTE, load_arm, spheres_from_urdf
from cdmp.robots.urdf import fk as fk_ref

# a small arm with every joint kind: a general-axis revolute, a prismatic, a continuous,
# a mimic of the prismatic, a held (unplanned) joint and fixed links with and without geometry
ARM = """<robot name="toy">
  <link name="base"><collision><geometry><box size="0.2 0.2 0.1"/></geometry></collision></link>
  <link name="a"><collision><origin xyz="0 0 0.1"/><geometry><cylinder radius="0.03" length="0.2"/></geometry></collision></link>
  <link name="b"><collision><geometry><sphere radius="0.04"/></geometry></collision></link>
  <link name="c"><collision><geometry><sphere radius="0.02"/></geometry></collision></link>
  <link name="mount"/>
  <link name="tip"><collision><geometry><sphere radius="0.01"/></geometry></collision></link>
  <link name="twin"><collision><geometry><sphere radius="0.01"/></geometry></collision></link>
  <link name="held"><collision><geometry><sphere radius="0.01"/></geometry></collision></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="a"/>
    <origin xyz="0 0 0.05" rpy="0.1 0.2 0.3"/><axis xyz="1 1 0"/><limit lower="-2" upper="2"/></joint>
  <joint name="j2" type="prismatic"><parent link="a"/><child link="b"/>
    <origin xyz="0 0 0.2"/><axis xyz="0 0 1"/><limit lower="0" upper="0.3"/></joint>
  <joint name="j3" type="continuous"><parent link="b"/><child link="mount"/>
    <origin xyz="0.1 0 0" rpy="0 1.0 0"/><axis xyz="0 1 0"/></joint>
  <joint name="fixed" type="fixed"><parent link="mount"/><child link="c"/><origin xyz="0 0 0.05"/></joint>
  <joint name="j4" type="revolute"><parent link="c"/><child link="tip"/>
    <origin xyz="0 0 0.05"/><axis xyz="0 0 1"/><limit lower="-1" upper="1"/></joint>
  <joint name="mim" type="prismatic"><parent link="b"/><child link="twin"/>
    <origin xyz="0 0.05 0"/><axis xyz="0 1 0"/><limit lower="0" upper="1"/><mimic joint="j2" multiplier="-2" offset="0.01"/></joint>
  <link name="flange"/>
  <joint name="flange_joint" type="fixed"><parent link="tip"/><child link="flange"/><origin xyz="0 0 0.02"/></joint>
  <joint name="grip" type="prismatic"><parent link="c"/><child link="held"/>
    <axis xyz="1 0 0"/><limit lower="0" upper="0.04"/></joint>
</robot>"""


@pytest.fixture
def toy(tmp_path):
    f = tmp_path / "toy.urdf"
    f.write_text(ARM)
    return load_arm(f, planned_joints=["j1", "j2", "j3", "j4"], held={"grip": 0.03})


def _kernel_fk(ch: Chain, q: np.ndarray) -> np.ndarray:
    frames = np.empty((len(ch.parent), 3, 4))
    link_frames_nb(np.asarray(q, float), *ch.arrays(), frames)
    return frames


def test_every_joint_kind_is_read(toy):
    assert toy.joints == ("j1", "j2", "j3", "j4")
    # kept: the root, what a joint moves (mount, without geometry), what has geometry;
    # folded: a fixed link without geometry (flange), a held joint's link keeps its geometry
    assert toy.links == ("base", "a", "b", "mount", "c", "held", "tip", "twin")
    assert toy.represent["flange"][0] == toy.links.index("tip")
    assert toy.kind[toy.links.index("a")] == REVOLUTE  # axis (1, 1, 0): the general path
    assert toy.kind[toy.links.index("b")] == PRISMATIC
    twin = toy.links.index("twin")
    assert toy.joint[twin] == 1 and toy.scale[twin] == -2 and toy.offset[twin] == 0.01
    np.testing.assert_allclose(toy.lower, [-2, 0, -np.pi, -1])


def test_the_three_forward_kinematics_agree(toy):
    rng = np.random.default_rng(0)
    q = rng.uniform(toy.lower, toy.upper, (20, toy.dof))
    ref = fk_ref(toy, q)
    ch = chain_of(toy)
    for i in range(len(q)):
        np.testing.assert_allclose(_kernel_fk(ch, q[i]), ref[i, :, :3], atol=1e-12)
    got = TorchFK(ch).double()(torch.as_tensor(q)).numpy()
    np.testing.assert_allclose(got, ref, atol=1e-12)
    # the mimic and the held joint do what they say
    twin, b = toy.links.index("twin"), toy.links.index("b")
    rel = np.linalg.inv(ref[:, b]) @ ref[:, twin]
    np.testing.assert_allclose(rel[:, 1, 3], 0.05 + (-2 * q[:, 1] + 0.01), atol=1e-12)
    held, c = toy.links.index("held"), toy.links.index("c")
    np.testing.assert_allclose((np.linalg.inv(ref[:, c]) @ ref[:, held])[:, 0, 3], 0.03)


def test_moveit_panda_fk_matches_pybullet():
    import pybullet as pb

    from cdmp.robots.panda.bullet import collision_urdf
    from cdmp.robots.panda.kinematics import urdf_path

    d = description("moveit")
    f = asset_dir() / ".pybullet-test.urdf"
    f.write_text(collision_urdf(urdf_path("moveit")))
    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(f), useFixedBase=True, physicsClientId=cid)
        names = {pb.getJointInfo(body, i, physicsClientId=cid)[12].decode(): i
                 for i in range(pb.getNumJoints(body, physicsClientId=cid))}  # fmt: skip
        joints = {pb.getJointInfo(body, i, physicsClientId=cid)[1].decode(): i
                  for i in range(pb.getNumJoints(body, physicsClientId=cid))}  # fmt: skip
        q = np.random.default_rng(1).uniform(d.lower, d.upper, (5, 7))
        ref = fk_ref(d, q)
        for n in range(len(q)):
            for k, j in enumerate(d.joints):
                pb.resetJointState(body, joints[j], q[n, k], physicsClientId=cid)
            for li, name in enumerate(d.links[1:], start=1):
                st = pb.getLinkState(body, names[name], computeForwardKinematics=True,
                                     physicsClientId=cid)  # fmt: skip
                np.testing.assert_allclose(ref[n, li, :3, 3], st[4], atol=1e-6)
    finally:
        pb.disconnect(cid)
        f.unlink()


def test_srdf_pairs_and_limits():
    d = description("moveit")
    assert d.dof == 7 and len(d.links) == 11
    # the SRDF leaves 21 link pairs checked (adjacent pairs never are)
    assert len(d.self_pairs) == 21
    assert all(d.parent[b] != a and d.parent[a] != b for a, b in d.self_pairs)
    soft = load_arm(asset_dir() / "panda.urdf", asset_dir() / "panda.srdf", soft_limits=True)
    assert (soft.lower >= d.lower).all() and (soft.upper <= d.upper).all()
    assert (soft.upper < d.upper).any()
    bare = load_arm(asset_dir() / "panda.urdf", planned_joints=list(d.joints))
    assert len(bare.self_pairs) > len(d.self_pairs)  # without the SRDF: all but adjacent


def test_spheres_from_a_spherized_urdf():
    d = description("moveit")
    link, xyzr = spheres_from_urdf(d, asset_dir() / "panda_spherized.urdf")
    assert len(link) == 59 and (np.diff(link) >= 0).all() and (xyzr[:, 3] > 0).all()
    assert set(link) == set(range(len(d.links)))


@pytest.mark.parametrize(
    "change,field",
    [
        ('<limit lower="-2" upper="2"/>', "joint[j1].limit"),
        ('<axis xyz="1 1 0"/>', "joint[j1].axis"),
        ('<parent link="base"/>', "joint[j1]"),
    ],
)
def test_bad_descriptions_name_the_field(tmp_path, change, field):
    bad = {
        "joint[j1].limit": ARM.replace(change, ""),
        "joint[j1].axis": ARM.replace(change, '<axis xyz="0 0 0"/>'),
        "joint[j1]": ARM.replace(change, '<parent link="nowhere"/>'),
    }[field]
    f = tmp_path / "bad.urdf"
    f.write_text(bad)
    with pytest.raises(InputError) as e:
        load_arm(f, planned_joints=["j1", "j2", "j3", "j4"])
    assert field in str(e.value) and "bad.urdf" in str(e.value)


def test_missing_mesh_and_not_xml(tmp_path):
    f = tmp_path / "m.urdf"
    f.write_text(ARM.replace('<sphere radius="0.04"/>', '<mesh filename="package://x/nope.obj"/>'))
    with pytest.raises(InputError, match="nope.obj"):
        load_arm(f, planned_joints=["j1"])
    f.write_text("<robot")
    with pytest.raises(InputError, match="not a readable URDF"):
        load_arm(f)
