"""How fast the arm's spheres move along a straight motion: the bounds conservative
advancement steps by, shared by the true check's certificate
(:func:`cdmp.robots.panda.collision.certified_reach_nb`) and the point cloud's
(:func:`cdmp.learned.cloud_kernels.cloud_motions_certified_nb`).

Two bounds, per unit of a motion ``dq`` (its share ``s`` from 0 to 1):

* **in any configuration**: a sphere moves at most ``reach[s] . |dq|``
  (:attr:`~cdmp.robots.panda.collision.PandaModel.reach`: each joint's rate times the
  farthest the sphere can be from that joint);
* **taken at the state it stands at**: a revolute joint moves a point at its rate times the
  point's distance from the joint's axis *there* (``v0``, :func:`speeds_at_nb`), and that
  distance changes only through the joints below it on the chain, so the speed grows at
  most at ``v1`` (:func:`motion_growth_nb`, from
  :attr:`~cdmp.robots.panda.collision.PandaModel.chain_reach`).

Over a share ``ds`` a point moves at most ``_disp(vg, v0, v1, ds)``, the lesser of the two;
:func:`_lasts` inverts it: how long a clearance lasts.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from cdmp.robots.panda.kinematics import joint_axis_nb


@nb.njit(cache=True, inline="always")
def _disp(vg, v0, v1, ds) -> float:
    """The most a point moves over a share ``ds`` of a motion: at most ``vg`` per unit of it
    in any configuration, and at a speed that starts at ``v0`` and grows at most ``v1`` per
    unit of it; both bound it, so the lesser does."""
    return min(ds * vg, ds * (v0 + 0.5 * v1 * ds))


@nb.njit(cache=True, inline="always")
def _lasts(c, vg, v0, v1) -> float:
    """The largest share ``ds`` with :func:`_disp` ``(vg, v0, v1, ds) <= c`` (``c > 0``):
    the longer of what each bound allows."""
    den = v0 + np.sqrt(v0 * v0 + 2.0 * v1 * c)
    local = 2.0 * c / den if den > 0.0 else np.inf
    return max(local, c / vg if vg > 0.0 else np.inf)


@nb.njit(cache=True, inline="always")
def _rate(frames, node, kind, axis, w, px, py, pz) -> float:
    """How fast joint ``node`` (rate ``w``: |scale x dq|) moves the point ``p``: ``w`` times
    its distance from the joint's axis (prismatic: ``w``)."""
    if kind[node] == 3:
        return w
    f = frames[node]
    ax, ay, az = joint_axis_nb(f, kind[node], axis[node])
    rx, ry, rz = px - f[0, 3], py - f[1, 3], pz - f[2, 3]
    t = ax * rx + ay * ry + az * rz
    ex, ey, ez = rx - t * ax, ry - t * ay, rz - t * az
    return w * np.sqrt(ex * ex + ey * ey + ez * ez)


@nb.njit(cache=True)
def motion_growth_nb(dq, kin, chain, below, below_r, v1, v1_r, turn):
    """What the speed bound of :func:`speeds_at_nb` needs of a motion ``dq (dof,)``,
    per sphere ``(S,)``: how fast it can grow per unit of the motion, for the centre
    (``v1``) and for any point of the sphere (``v1_r``), and ``turn``, the sum of its
    chain's revolute rates |scale dq_j| (a point ``r`` from the centre moves at most
    ``r x turn`` faster than it). Each revolute joint of the chain turns a point at its rate
    times the point's distance from the joint's axis, and that distance changes at most at
    ``below[s, c] . |dq|`` (:attr:`~cdmp.robots.panda.collision.PandaModel.chain_reach`)."""
    joint, kind, scale = kin[2], kin[3], kin[5]
    for s in range(chain.shape[0]):
        a, b, w = 0.0, 0.0, 0.0
        for c in range(chain.shape[1]):
            node = chain[s, c]
            if node < 0:
                break
            if kind[node] == 3:
                continue
            rate = abs(scale[node] * dq[joint[node]])
            ra, rb = 0.0, 0.0
            for j in range(dq.shape[0]):
                ra += below[s, c, j] * abs(dq[j])
                rb += below_r[s, c, j] * abs(dq[j])
            a += rate * ra
            b += rate * rb
            w += rate
        v1[s], v1_r[s], turn[s] = a, b, w


@nb.njit(cache=True)
def speeds_at_nb(frames, centres, dq, kin, s_link, s_local, chain, turn, v0, link_v0, link_m0):
    """The speed bound taken at a state whose link ``frames (L, 3, 4)`` and sphere
    ``centres (S, 3)`` are placed, along ``dq``: each sphere's centre moves at ``v0 (S,)``
    there (the sum over its chain's joints of :func:`_rate`), every centre of link ``l`` at
    most at ``link_v0 (L,)`` and every point of its spheres at most at ``link_m0 (L,)`` (the
    largest ``v0 + radius x turn``; 0 for a link without spheres). Along the motion those
    speeds grow at most at :func:`motion_growth_nb`'s rates, so over a share ``ds`` a point
    moves at most ``ds (v0 + v1 ds / 2)``."""
    joint, kind, axis, scale = kin[2], kin[3], kin[4], kin[5]
    link_v0[:] = 0.0
    link_m0[:] = 0.0
    for k in range(s_link.shape[0]):
        li = s_link[k]
        cx, cy, cz = centres[k, 0], centres[k, 1], centres[k, 2]
        v = 0.0
        for c in range(chain.shape[1]):
            node = chain[k, c]
            if node < 0:
                break
            v += _rate(frames, node, kind, axis, abs(scale[node] * dq[joint[node]]), cx, cy, cz)
        v0[k] = v
        link_v0[li] = max(link_v0[li], v)
        link_m0[li] = max(link_m0[li], v + s_local[k, 3] * turn[k])
