import numpy as np
import pytest

from cdmp.experts.ompl_planner import (
    ExpertConfig,
    OMPLExpert,
    resample_keep_vertices,
    resample_uniform,
)
from cdmp.robots import Disk2D, path_valid
from cdmp.scenes.nav2d import make_problem_set
from cdmp.types import Box2D

pytestmark = pytest.mark.ompl


class _Counting:
    """Certifies as ``inner`` does (its own search test), counts the motions each call asks
    about, and with ``refuse_first`` refuses the whole first path it is asked."""

    def __init__(self, inner, refuse_first=False):
        self.inner, self.asked, self.refuse_first = inner, [], refuse_first

    def for_search(self):
        return self.inner

    def states_valid(self, q):
        return self.inner.states_valid(q)

    def motions_valid(self, qa, qb):
        self.asked.append(len(qa))
        ok = self.inner.motions_valid(qa, qb)
        if self.refuse_first and len(self.asked) == 1:
            return np.zeros(len(qa), bool)
        return ok


def test_expert_returns_valid_fixed_length_plans():
    robot = Disk2D(0.03)
    ps = make_problem_set(30, seed=11)
    for planner in ("rrt-connect", "rrt-star"):
        expert = OMPLExpert(robot, ExpertConfig(planner=planner, time_limit=0.1, clearance=0.01))
        solved = 0
        for p in ps.problems:
            traj, info = expert.plan(p.obstacles, p.start, p.goal)
            if traj is None:
                continue
            solved += 1
            assert traj.shape == (65, 2)
            np.testing.assert_array_equal(traj[0], p.start)
            np.testing.assert_array_equal(traj[-1], p.goal)
            assert path_valid(robot.bind(p.obstacles), traj)
        assert solved >= 27


def test_unsolvable_gives_none():
    robot = Disk2D(0.05)
    # the goal is boxed in
    walls = [
        Box2D((0.5, 0.7), (0.4, 0.05)),
        Box2D((0.5, 0.3), (0.4, 0.05)),
        Box2D((0.3, 0.5), (0.05, 0.4)),
        Box2D((0.7, 0.5), (0.05, 0.4)),
    ]
    traj, info = OMPLExpert(robot, ExpertConfig(time_limit=0.05)).plan(
        walls, np.array([-0.5, -0.5]), np.array([0.5, 0.5])
    )
    assert traj is None and "error" in info


def test_named_and_raw_ompl_planners():
    robot = Disk2D(0.03)
    p = make_problem_set(1, seed=2).problems[0]
    for name in ("bit-star", "ompl:LBKPIECE1"):
        traj, _ = OMPLExpert(robot, ExpertConfig(planner=name, time_limit=0.2)).plan(
            p.obstacles, p.start, p.goal
        )
        assert traj is not None and path_valid(robot.bind(p.obstacles), traj)
    for name in ("teleport", "ompl:Teleport", "ompl:PathSimplifier"):  # no OMPL planner
        with pytest.raises(ValueError, match="unknown OMPL planner"):
            ExpertConfig(planner=name)


def test_resampling():
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 3.0]])
    u = resample_uniform(path, 9)
    assert u.shape == (9, 2)
    np.testing.assert_allclose(np.linalg.norm(np.diff(u, axis=0), axis=1), 0.5)
    k = resample_keep_vertices(path, 9)
    assert k.shape == (9, 2)
    assert any(np.allclose(r, [1.0, 0.0]) for r in k)  # the corner survives
    assert resample_keep_vertices(path, 2) is None
    # every vertex exactly, the last included (an end at a joint limit stays within it)
    odd = np.array([[0.1, 0.7], [0.3, -2.7541588563828316], [2.9671, 2.9671]])
    k = resample_keep_vertices(odd, 10)
    assert all((k == v).all(axis=1).any() for v in odd)
    np.testing.assert_array_equal(k[-1], odd[-1])


def test_hybrid_spline_lowers_jerk_and_stays_valid():
    from dataclasses import replace

    from cdmp.experts.ompl_planner import jerk, seed_ompl
    from cdmp.scenes import make_domain

    d = make_domain("panda-cubby")
    robot = d.robot()
    bent = 0
    for i in range(4):
        p = d.sample(4, i)
        got = {}
        for spline in (False, True):
            seed_ompl(1)
            traj, _ = OMPLExpert(robot, replace(d.expert_config(), spline=spline)).plan(
                p.obstacles, p.start, p.goal
            )
            assert traj is not None and path_valid(robot.bind(p.obstacles), traj)
            got[spline] = jerk(traj)
        assert got[True] <= got[False] + 1e-9
        bent += got[False] > 1e-3
    assert bent  # at least one plan was not straight, and its jerk went down


def test_a_searched_motion_the_certificate_rejects_is_mended_locally():
    """The Panda's search samples motions; a motion that grazes a ball between its samples
    is planned again with the certified check, and the mended path is certified."""
    import time

    from cdmp.experts.ompl_planner import ExpertConfig, OMPLExpert
    from cdmp.robots import make_robot
    from cdmp.types import Sphere

    # the legacy Panda, whose spheres are its geometry: a ball that grazes a sphere collides
    robot = make_robot("panda", {"description": "legacy"})
    m = robot.model
    qa = np.array([0.0, 0.3, 0.0, -1.2, 0.0, 1.6, 0.785])
    qb = qa.copy()
    qb[0] += 0.6
    steps = int(np.ceil(0.6 / robot.resolution))
    w = m.centres_np((qa + (0.5 + steps // 2) / steps * (qb - qa))[None])[0]
    k = int(np.argmax(np.linalg.norm(w[:, :2], axis=1) + m.s_local[:, 3]))
    out = w[k] - np.array([0.0, 0.0, w[k, 2]])
    ball = Sphere(tuple(w[k] + out / np.linalg.norm(out) * (m.s_local[k, 3] + 0.0038)), 0.004)
    checker = robot.bind([ball])
    path = np.stack([qa, qb])
    assert checker.for_search().motions_valid(qa[None], qb[None])[0]
    assert not path_valid(checker, path)
    expert = OMPLExpert(robot, ExpertConfig("rrt-connect", 2.0, range=0.5))
    for search in (None, checker.for_search()):  # searched certified, or sampled + certified
        info: dict = {}
        mended = expert._mend(checker, path, expert.config, time.perf_counter(), info, search)
        assert mended is not None and info["mended"] == 1 and len(mended) > 2
        np.testing.assert_array_equal(mended[[0, -1]], path)
        assert path_valid(checker, mended)


def test_a_search_that_ends_early_is_made_again_while_time_is_left(monkeypatch):
    """Under a time budget a search whose path is rejected (or cannot be resampled) is
    retried with the time left; under an iteration budget (expert data, no clock) it is
    not, so a shard's plans never hang on the clock."""
    robot = Disk2D(0.03)
    p = make_problem_set(1, seed=11).problems[0]
    real = OMPLExpert._plan_once
    calls = {"n": 0}

    def flaky(self, *args):
        calls["n"] += 1
        if calls["n"] <= 2:
            args[-1]["error"] = "no valid resampling to n_states"
            return None
        return real(self, *args)

    monkeypatch.setattr(OMPLExpert, "_plan_once", flaky)
    traj, info = OMPLExpert(robot, ExpertConfig(time_limit=5.0)).plan(p.obstacles, p.start, p.goal)
    assert traj is not None and info["retries"] == 2 and "error" not in info
    assert path_valid(robot.bind(p.obstacles), traj)
    calls["n"] = 0
    counted = ExpertConfig(time_limit=5.0, iterations=2000)
    traj, info = OMPLExpert(robot, counted).plan(p.obstacles, p.start, p.goal)
    assert traj is None and calls["n"] == 1 and info["error"].startswith("no valid")


def test_shorten_keeps_a_plan_valid_its_ends_and_its_states_and_makes_it_shorter():
    """``OMPLExpert.shorten``: a valid zig-zag around a box comes back shorter, still valid
    (every motion), its ends exact and at least as many states; a straight plan (nothing to
    shorten) and a plan the check refuses once shortcut come back None."""
    from cdmp.experts.ompl_planner import seed_ompl

    seed_ompl(0)
    robot = Disk2D(0.03)
    wall = [Box2D((0.0, 0.0), (0.1, 0.8), 0.0)]
    truth = robot.bind(wall)
    t = np.linspace(0, 1, 33)
    around = np.c_[-0.8 + 1.6 * t, 0.6 * np.sin(np.pi * t) + 0.1 * np.sin(9 * np.pi * t)]
    assert path_valid(truth, around)
    expert = OMPLExpert(robot, ExpertConfig("rrt-connect"))
    short = expert.shorten(truth, around)
    assert short is not None and len(short) >= len(around)
    np.testing.assert_array_equal(short[[0, -1]], around[[0, -1]])
    assert path_valid(truth, short)
    length = lambda p: np.linalg.norm(np.diff(p, axis=0), axis=1).sum()  # noqa: E731
    assert length(short) < 0.9 * length(around)
    straight = np.linspace([-0.8, 0.6], [0.8, 0.6], 17)
    assert path_valid(truth, straight) and expert.shorten(truth, straight) is None

    class Refuses:  # the search test passes everything, the certification nothing
        def __init__(self, inner):
            self.inner = inner

        def for_search(self):
            return self.inner

        def states_valid(self, q):
            return self.inner.states_valid(q)

        def motions_valid(self, qa, qb):
            return np.zeros(len(qa), bool)

    assert expert.shorten(Refuses(truth), around) is None


def test_a_searched_path_is_shortcut_before_it_is_certified():
    """A path found with the cheaper search check is shortcut against it first, and only
    the shortcut is certified (its motions alone are asked of the certifying check), when it
    passes; the plan is valid, its ends exact. A certification that refuses the shortcut
    leaves the search's own path to be certified, as found."""
    from cdmp.experts.ompl_planner import seed_ompl

    seed_ompl(1)
    robot = Disk2D(0.03)
    wall = [Box2D((0.0, 0.0), (0.1, 1.2), 0.0)]
    truth = robot.bind(wall)

    start, goal = np.array([-0.8, -0.2]), np.array([0.8, 0.1])
    cfg = ExpertConfig("rrt-connect", 2.0, smooth=False, n_states=None)
    check = _Counting(truth)
    traj, info = OMPLExpert(robot, cfg).plan_checked(check, start, goal)
    assert traj is not None and path_valid(truth, traj)
    np.testing.assert_array_equal(traj[[0, -1]], np.stack([start, goal]))
    assert check.asked == [len(traj) - 1]  # the shortcut plan's motions, once
    refusing = _Counting(truth, refuse_first=True)  # the first path asked: the shortcut
    traj, info = OMPLExpert(robot, cfg).plan_checked(refusing, start, goal)
    assert traj is not None and path_valid(truth, traj)
    assert len(refusing.asked) == 2 and refusing.asked[1] == len(traj) - 1
    assert refusing.asked[1] >= refusing.asked[0]  # the search's path: no fewer motions


def test_certify_last_certifies_the_final_plan_once_and_falls_back_where_refused():
    """``certify_last``: the post-processing runs against the cheaper search test and the
    certifying check is asked about the final plan alone (its motions, once), which is
    valid, of ``n_states`` states, its ends exact. Where that certification refuses it, the
    found path is certified and post-processed step by step: the very plan that
    ``certify_last=False`` makes from the same seed."""
    from dataclasses import replace

    from cdmp.experts.ompl_planner import seed_ompl

    robot = Disk2D(0.03)
    wall = [Box2D((0.0, 0.0), (0.1, 1.2), 0.0)]
    truth = robot.bind(wall)

    start, goal = np.array([-0.8, -0.2]), np.array([0.8, 0.1])
    last = ExpertConfig("rrt-connect", 2.0, n_states=33, spline=True, certify_last=True)
    each = replace(last, certify_last=False)
    plans = {}
    for name, cfg, check in (("last", last, _Counting(truth)), ("each", each, _Counting(truth)),
                             ("refused", last, _Counting(truth, refuse_first=True))):  # fmt: skip
        seed_ompl(3)
        traj, info = OMPLExpert(robot, cfg).plan_checked(check, start, goal)
        assert traj is not None and traj.shape == (33, 2) and path_valid(truth, traj)
        np.testing.assert_array_equal(traj[[0, -1]], np.stack([start, goal]))
        plans[name] = (traj, info, check.asked)
    assert plans["last"][2] == [32]  # the final plan's 32 motions, and nothing else
    assert "certify_last_refused" not in plans["last"][1]
    assert len(plans["each"][2]) >= 3  # the shortcut, the B-spline, the resampling, ...
    assert plans["refused"][1]["certify_last_refused"] == 1
    np.testing.assert_array_equal(plans["refused"][0], plans["each"][0])
    assert plans["refused"][2][1:] == plans["each"][2]  # then step by step, as without


def test_certify_last_panda_plans_are_certified():
    """The Panda's expert (``certify_last`` on by the domain) returns plans that the
    certified true check passes, every motion included."""
    from cdmp.experts.ompl_planner import seed_ompl
    from cdmp.scenes import make_domain

    domain = make_domain("panda-mixed")
    cfg = domain.expert_config()
    assert cfg.certify_last
    seed_ompl(5)
    expert = OMPLExpert(domain.robot(), cfg)
    solved = 0
    for i in range(3):
        p = domain.sample(4242, i)
        traj, info = expert.plan(p.obstacles, p.start, p.goal)
        if traj is None:
            continue
        solved += 1
        assert traj.shape == (cfg.n_states, 7)
        assert path_valid(domain.robot().bind(p.obstacles), traj)
    assert solved >= 2
