import numpy as np

from cdmp.learned.cloud_kernels import local_speeds_nb
from cdmp.robots.panda.kinematics import link_frames_nb
from cdmp.robots.panda.robot import Panda
from cdmp.robots.panda.speeds import _disp, _lasts, motion_growth_nb


def test_lasts_inverts_disp():
    """How long a clearance lasts (``_lasts``) is the largest share over which the bound
    ``_disp`` moves a point no farther than it: at that share the point moves the whole
    clearance, a little beyond it more."""
    g = np.random.default_rng(4)
    for _ in range(500):
        vg, v0, v1 = g.uniform(0.01, 3.0), g.uniform(0.0, 3.0), g.uniform(0.0, 10.0)
        v0 = min(v0, vg)
        c = g.uniform(1e-4, 0.5)
        ds = _lasts(c, vg, v0, v1)
        assert _disp(vg, v0, v1, ds) <= c * (1 + 1e-12)
        assert np.isclose(_disp(vg, v0, v1, ds), c, rtol=1e-9)
        assert _disp(vg, v0, v1, ds * 1.001) > c


def test_the_speed_bound_taken_at_a_state_holds_along_the_motion():
    """Conservative advancement also takes each sphere's speed at the state it stands at
    (``local_speeds_nb``: the joints' rates times the distance from their axes) and lets it
    grow at ``motion_growth_nb``'s rate: on random motions of both Pandas, no centre, and
    no point of a sphere, moves farther over a share ``ds`` than that bound allows (checked
    at 200 states along it); and that bound is tighter than the one from the joints' reach
    in any configuration on most motions."""
    g = np.random.default_rng(11)
    tighter = []
    for panda in (Panda(), Panda(description="legacy")):
        m = panda.model
        kin = m.kinematics()
        chain, below, below_r = m.chain_reach
        n_s, n_l = len(m.s_link), len(m.origin)
        frames = np.empty((n_l, 3, 4))
        v0, lv0, lm0 = np.empty(n_s), np.empty(n_l), np.empty(n_l)
        v1, v1r, turn = np.empty(n_s), np.empty(n_s), np.empty(n_s)
        for _ in range(40):
            q = g.uniform(m.lower, m.upper)
            dq = g.normal(size=7) * g.choice([0.05, 0.5, 2.0])
            motion_growth_nb(dq, kin, chain, below, below_r, v1, v1r, turn)
            local_speeds_nb(q, dq, kin, m.s_link, m.s_local, chain, turn, frames,
                            np.empty((n_s, 3)), v0, lv0, lm0)  # fmt: skip
            ds = g.uniform(0.05, 1.0)
            ts = np.linspace(0.0, ds, 200)
            c = m.centres_np(q + ts[:, None] * dq)  # (200, S, 3)
            moved = np.linalg.norm(c - c[:1], axis=2).max(axis=0)
            bound = ds * (v0 + 0.5 * v1 * ds)
            assert (moved <= bound + 1e-9).all()
            assert (v0 <= lv0[m.s_link] + 1e-12).all()
            # a point on each sphere's surface, fixed to its link: at most its link's bound
            u = g.normal(size=(n_s, 3))
            u *= m.s_local[:, 3:] / np.linalg.norm(u, axis=1, keepdims=True)
            surf = []
            for t in ts:
                f = np.empty((n_l, 3, 4))
                link_frames_nb(q + t * dq, *kin, f)
                rot = f[m.s_link, :, :3]
                surf.append(np.einsum("sij,sj->si", rot, m.s_local[:, :3] + u) + f[m.s_link, :, 3])
            surf = np.array(surf)
            moved_p = np.linalg.norm(surf - surf[:1], axis=2).max(axis=0)
            lv1 = np.zeros(n_l)
            np.maximum.at(lv1, m.s_link, v1r)
            mesh = ds * (lm0[m.s_link] + 0.5 * lv1[m.s_link] * ds)
            assert (moved_p <= mesh + 1e-9).all()
            old = m.reach @ np.abs(dq) * ds
            k = old > 0
            tighter.append(np.median(bound[k] / old[k]))
    assert np.median(tighter) < 0.9
