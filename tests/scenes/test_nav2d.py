import numpy as np
import pytest

from cdmp.geometry import Scene2D
from cdmp.geometry.shapes2d import segments_free_nb
from cdmp.io import problems_to_json
from cdmp.scenes import make_domain
from cdmp.scenes.nav2d import Nav2DConfig, make_problem_set
from cdmp.types import Box2D, Circle


def test_deterministic_for_a_seed():
    a = problems_to_json(make_problem_set(20, seed=5))
    b = problems_to_json(make_problem_set(20, seed=5))
    c = problems_to_json(make_problem_set(20, seed=6))
    assert a == b
    assert a != c


def test_problem_is_a_function_of_seed_and_index():
    full = make_problem_set(10, seed=3)
    tail = make_problem_set(3, seed=3, start_index=7)
    assert problems_to_json(tail)["problems"] == problems_to_json(full)["problems"][7:]


def test_ranges_and_blocked_share():
    cfg = Nav2DConfig()
    ps = make_problem_set(300, seed=0, cfg=cfg)
    blocked = 0
    from cdmp.robots import Disk2D

    robot = Disk2D(cfg.radius)
    for p in ps.problems:
        assert cfg.min_obstacles <= len(p.obstacles) <= cfg.max_obstacles
        for o in p.obstacles:
            if isinstance(o, Box2D):
                assert all(cfg.min_size <= s <= cfg.max_size for s in o.size)
            else:
                assert isinstance(o, Circle)
                assert cfg.min_size <= 2 * o.radius <= cfg.max_size
        checker = robot.bind(p.obstacles)
        assert checker.states_valid(np.stack([p.start, p.goal])).all()
        assert np.linalg.norm(p.goal - p.start) >= 1.0
        scene = Scene2D.from_obstacles(p.obstacles)
        blocked += not segments_free_nb(
            p.start[None],
            p.goal[None],
            scene.boxes,
            scene.circles,
            cfg.radius,
            robot.lower,
            robot.upper,
        )[0]
    assert blocked / len(ps) >= 0.8


def test_domain_pack_unpack_round_trip():
    d = make_domain("nav2d")
    ps = make_problem_set(5, seed=1)
    packed = d.pack(ps.problems)
    for i, p in enumerate(ps.problems):
        row = {k: v[i] for k, v in packed.items()}
        back = d.unpack(row)
        assert sorted(map(repr, back)) == sorted(map(repr, p.obstacles))


def test_bad_config():
    with pytest.raises(ValueError):
        Nav2DConfig(min_obstacles=5, max_obstacles=2)
