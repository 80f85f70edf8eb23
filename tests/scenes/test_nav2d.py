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


@pytest.mark.parametrize("layout", ["walls", "rooms", "narrow", "dense", "corridors", "mixed"])
def test_other_layouts_are_pure_functions_of_seed_and_index_with_free_ends(layout):
    from cdmp.robots import Disk2D

    d = make_domain(f"nav2d-{layout}")
    a = [d.sample(4, i) for i in range(12)]
    b = [d.sample(4, i) for i in (11, 3)]  # in another order: the same problems
    assert (
        problems_to_json(d.problem_set(b))["problems"]
        == problems_to_json(d.problem_set([a[11], a[3]]))["problems"]
    )
    robot = Disk2D(0.03)
    for p in a:
        assert len(p.obstacles) <= d.max_obstacles
        check = robot.bind(p.obstacles)
        assert check.states_valid(np.stack([p.start, p.goal])).all()
        assert np.linalg.norm(p.goal - p.start) >= 1.0
    if layout != "mixed":
        assert all(layout in p.tags for p in a)
    else:  # a mixture: more than one layout among 12
        assert len({p.tags[-1] for p in a}) > 1
    packed = d.pack(a)  # fits the dataset arrays
    assert packed["boxes"].shape[1] == d.max_obstacles


def test_the_default_layout_makes_the_problems_it_made_before():
    """Adding layouts left the project's nav2d problems and dataset fingerprints as they were
    (the default's config dict has no layout key; its generator draws as before)."""
    d = make_domain("nav2d")
    assert "layout" not in d.config_dict()
    p = d.sample(0, 0)
    assert p.tags == ["nav2d"]
    assert problems_to_json(make_problem_set(3, seed=5))["problems"][0]["id"] == "nav2d-5-000000"


@pytest.mark.parametrize("layout", ["rooms", "corridors"])
def test_rooms_are_joined_by_doors_and_every_corridor_reached(layout):
    """Every room of a rooms layout reaches every other, and a maze's spanning tree joins
    every cell: the expert solves start to goal."""
    from cdmp.experts.ompl_planner import OMPLExpert
    from cdmp.robots import Disk2D

    d = make_domain(f"nav2d-{layout}")
    robot = Disk2D(0.03)
    expert = OMPLExpert(robot, d.expert_config())
    solved = sum(expert.plan(d.sample(9, i).obstacles, d.sample(9, i).start,
                             d.sample(9, i).goal)[0] is not None for i in range(10))  # fmt: skip
    assert solved == 10


def test_a_mixture_without_one_layout_never_draws_it_and_keeps_old_fingerprints():
    from collections import Counter

    from cdmp.scenes.nav2d import DEFAULT_MIXTURE, MIXABLE

    d = make_domain("nav2d-mixed-no-walls")
    seen = Counter((d.sample(5, i).tags[1:] or ["clutter"])[0] for i in range(60))
    assert "walls" not in seen and set(seen) == set(DEFAULT_MIXTURE) - {"walls"}
    assert d.config_dict()["mixture"] == ["clutter", "rooms", "narrow", "dense"]
    # the full mixture and the clutter domain write no "mixture" field (their datasets'
    # fingerprints stay as they were)
    assert "mixture" not in make_domain("nav2d-mixed").config_dict()
    assert "mixture" not in make_domain("nav2d").config_dict()
    with pytest.raises(ValueError, match="mixture"):
        Nav2DConfig(layout="mixed", mixture=("clutter", "caves"))
    # the corridors came later: "mixed" never draws them (its problems are those it made
    # before), the six-layout world does, and its splits leave one of the six out
    assert "corridors" not in DEFAULT_MIXTURE and "corridors" in MIXABLE
    mixed = Counter((make_domain("nav2d-mixed").sample(5, i).tags[1:] or ["clutter"])[0]
                    for i in range(60))  # fmt: skip
    assert set(mixed) == set(DEFAULT_MIXTURE)
    world = Counter((make_domain("nav2d-world").sample(5, i).tags[1:] or ["clutter"])[0]
                    for i in range(90))  # fmt: skip
    assert set(world) == set(MIXABLE)
    # pinned: the first problems of seed 1253 as the five-layout code made them
    first = [make_domain("nav2d-mixed").sample(1253, i) for i in range(8)]
    assert [p.tags[-1] for p in first] == [
        "walls", "narrow", "walls", "dense", "walls", "rooms", "dense", "walls"
    ]  # fmt: skip
    assert np.allclose(first[0].start, [-0.799693, 0.876865], atol=1e-6)
    assert make_domain("nav2d-world-no-walls").config_dict()["mixture"] == [
        "clutter", "rooms", "narrow", "dense", "corridors"
    ]  # fmt: skip
