import numpy as np
import pytest

from cdmp.experts.ompl_planner import OMPLExpert, seed_ompl
from cdmp.robots.base import path_valid
from cdmp.scenes import make_domain

FAMILIES = ["panda-tabletop", "panda-cubby", "panda-merged-cubby", "panda-dresser", "panda-mixed"]


@pytest.mark.parametrize("name", FAMILIES)
def test_generator_is_deterministic_with_valid_ends(name):
    d = make_domain(name)
    robot = d.robot()
    a = [d.sample(7, i) for i in range(3)]
    b = [d.sample(7, i) for i in range(3)]
    for p, q in zip(a, b):
        np.testing.assert_array_equal(p.start, q.start)
        assert p.obstacles == q.obstacles
        checker = robot.bind(p.obstacles)
        assert checker.states_valid(np.stack([p.start, p.goal])).all()
        assert np.linalg.norm(p.start - p.goal) >= d.config.min_joint_distance
        assert "panda" in p.tags
    assert not np.array_equal(a[0].start, a[1].start)


@pytest.mark.ompl
def test_expert_solves_generated_problems_with_a_valid_fixed_length_plan():
    seed_ompl(0)
    d = make_domain("panda-mixed")
    robot = d.robot()
    expert = OMPLExpert(robot, d.expert_config())
    for i in range(4):
        p = d.sample(3, i)
        traj, info = expert.plan(p.obstacles, p.start, p.goal)
        assert traj is not None, info
        assert traj.shape == (d.n_states, 7)
        assert path_valid(robot.bind(p.obstacles), traj)
        np.testing.assert_allclose(traj[0], p.start)
        np.testing.assert_allclose(traj[-1], p.goal)
