"""pybullet's mesh collision for the same URDF: the independent check of the sphere model
(too slow for planning: ~100 µs per configuration)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from cdmp.robots.panda.kinematics import DEFAULT_DESCRIPTION, FINGER_OPENING, description, urdf_path
from cdmp.types import Cuboid, Cylinder, Obstacle, Sphere


def collision_urdf(urdf: Path) -> str:
    """The URDF's text with visual elements dropped and mesh files made absolute, so that
    pybullet loads the collision model alone (a description may ship no visual meshes)."""
    import xml.etree.ElementTree as ET

    root = ET.parse(urdf).getroot()
    for link in root.findall("link"):
        for v in link.findall("visual"):
            link.remove(v)
        for m in link.iter("mesh"):
            fn = m.get("filename", "").split("://", 1)[-1]
            m.set("filename", str((Path(urdf).parent / fn).resolve()))
    return ET.tostring(root, encoding="unicode")


class MeshChecker:
    """A DIRECT pybullet world with a Panda description's collision meshes (pybullet
    collides each mesh's convex hull) and a scene's primitives."""

    def __init__(self, obstacles: Sequence[Obstacle] = (), which: str = DEFAULT_DESCRIPTION):
        import tempfile

        import pybullet as pb

        self.pb = pb
        self.cid = pb.connect(pb.DIRECT)
        d = description(which)
        with tempfile.TemporaryDirectory() as tmp:
            f = Path(tmp) / "robot.urdf"
            f.write_text(collision_urdf(urdf_path(which)))
            self.robot = pb.loadURDF(str(f), useFixedBase=True, physicsClientId=self.cid)
        n = pb.getNumJoints(self.robot, physicsClientId=self.cid)
        info = [pb.getJointInfo(self.robot, i, physicsClientId=self.cid) for i in range(n)]
        jname = [i[1].decode() for i in info]
        links = d.links
        self.link_of = {-1: 0} | {
            i: links.index(info[i][12].decode()) for i in range(n) if info[i][12].decode() in links
        }
        self.arm = [jname.index(j) for j in d.joints]
        if which == "legacy":
            for f in ("panda_finger_joint1", "panda_finger_joint2"):
                pb.resetJointState(
                    self.robot, jname.index(f), FINGER_OPENING, physicsClientId=self.cid
                )
        self.bodies: list[int] = []
        self.set_scene(obstacles)

    def set_scene(self, obstacles: Sequence[Obstacle]) -> None:
        pb, cid = self.pb, self.cid
        for b in self.bodies:
            pb.removeBody(b, physicsClientId=cid)
        self.bodies = []
        for o in obstacles:
            q = (1.0, 0.0, 0.0, 0.0) if isinstance(o, Sphere) else o.quaternion
            orn = [q[1], q[2], q[3], q[0]]  # pybullet: [x, y, z, w]
            if isinstance(o, Cuboid):
                shape = pb.createCollisionShape(
                    pb.GEOM_BOX, halfExtents=[s / 2 for s in o.size], physicsClientId=cid
                )
            elif isinstance(o, Cylinder):
                shape = pb.createCollisionShape(
                    pb.GEOM_CYLINDER, radius=o.radius, height=o.height, physicsClientId=cid
                )
            elif isinstance(o, Sphere):
                shape = pb.createCollisionShape(
                    pb.GEOM_SPHERE, radius=o.radius, physicsClientId=cid
                )
            else:
                raise ValueError(f"not a 3D obstacle: {o.type}")
            self.bodies.append(
                pb.createMultiBody(0, shape, -1, list(o.center), orn, physicsClientId=cid)
            )

    def set_config(self, q: np.ndarray) -> None:
        for j, v in zip(self.arm, q):
            self.pb.resetJointState(self.robot, j, float(v), physicsClientId=self.cid)
        self.pb.performCollisionDetection(physicsClientId=self.cid)

    def env_collision(self, q: np.ndarray) -> bool:
        """Any link touches or penetrates an obstacle (distance <= 0)."""
        self.set_config(q)
        pb = self.pb
        return any(
            pb.getClosestPoints(self.robot, b, 0.0, physicsClientId=self.cid) for b in self.bodies
        )

    def env_distance(self, q: np.ndarray, within: float) -> float:
        """The meshes' smallest distance to any obstacle (negative: penetration), when it is
        below ``within``; ``inf`` otherwise."""
        self.set_config(q)
        pb, best = self.pb, np.inf
        for b in self.bodies:
            for c in pb.getClosestPoints(self.robot, b, within, physicsClientId=self.cid):
                best = min(best, c[8])
        return best

    def self_pairs(self, q: np.ndarray) -> set[tuple[int, int]]:
        """Link pairs ``(a, b)`` (link ids of the description, a < b) whose meshes touch."""
        self.set_config(q)
        out = set()
        for c in self.pb.getClosestPoints(self.robot, self.robot, 0.0, physicsClientId=self.cid):
            a, b = self.link_of.get(c[3]), self.link_of.get(c[4])
            if a is not None and b is not None and a != b:
                out.add((min(a, b), max(a, b)))
        return out

    def close(self) -> None:
        self.pb.disconnect(self.cid)


def random_primitives(rng: np.random.Generator, n: int = 20) -> list[Obstacle]:
    """``n`` random cuboids, cylinders and spheres around the arm (not over its base)."""
    out: list[Obstacle] = []
    while len(out) < n:
        c = rng.uniform([-0.9, -0.9, -0.1], [0.9, 0.9, 1.1])
        if np.linalg.norm(c[:2]) < 0.25:
            continue
        quat = tuple(rng.normal(size=4))
        k = len(out) % 3
        if k == 0:
            out.append(Cuboid(tuple(c), tuple(rng.uniform(0.03, 0.3, 3)), quat))
        elif k == 1:
            out.append(
                Cylinder(
                    tuple(c), float(rng.uniform(0.02, 0.12)), float(rng.uniform(0.05, 0.4)), quat
                )
            )
        else:
            out.append(Sphere(tuple(c), float(rng.uniform(0.03, 0.12))))
    return out
