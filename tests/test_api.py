"""The Python API, and the README's example run as written."""

import re
from pathlib import Path

import numpy as np
import pytest

import cdmp


def test_the_readme_example_runs():
    readme = (Path(__file__).parents[1] / "README.md").read_text()
    block = re.search(r"## Python\n.*?```python\n(.*?)```", readme, re.S).group(1)
    scope: dict = {}
    exec(compile(block, "README.md", "exec"), scope)  # noqa: S102 (our own README)
    plan = scope["plan"]
    assert plan.trajectory is not None and plan.trajectory.shape == (65, 2)
    assert plan.success and plan.valid_observed
    assert {"observe", "sample-L2", "sample-L1"} <= set(plan.record.stages)
    timed = plan.timed  # checked along its timed path against the obstacles
    assert timed.collision_free and timed.duration > 0 and timed.qd.shape == timed.q.shape
    np.testing.assert_array_equal(timed.q[[0, -1]], plan.trajectory[[0, -1]])


def test_plans_from_an_image_or_a_cloud_and_many_at_once():
    planner = cdmp.load_planner("cascade-norepair", robot="disk2d")
    wall = [cdmp.Box2D((0.0, 0.0), (0.1, 1.2), 0.0)]
    truth = planner.plan([-0.7, 0.0], [0.7, 0.0], obstacles=wall)
    from cdmp.learned.observe import observe_image

    img = observe_image(cdmp.Problem("x", wall, np.zeros(2), np.zeros(2)), planner.robot.bounds)
    seen = planner.plan([-0.7, 0.0], [0.7, 0.0], image=img)
    assert seen.success is None and seen.trajectory is not None  # nothing to score against
    many = planner.plan_many([{"start": [-0.7, 0.0], "goal": [0.7, 0.0], "obstacles": wall}] * 3)
    assert len(many) == 3 and all(p.trajectory.shape == (65, 2) for p in many)
    assert truth.trajectory is not None


def test_bad_calls_say_what_is_wrong():
    planner = cdmp.load_planner("rrt-connect", robot="disk2d")
    with pytest.raises(ValueError, match="2 values"):
        planner.plan([0.0, 0.0, 0.0], [0.5, 0.5], obstacles=[])
    with pytest.raises(ValueError, match="obstacles"):
        planner.plan([0.0, 0.0], [0.5, 0.5], pointcloud=np.zeros((5, 2)))
    ok = planner.plan([-0.5, -0.5], [0.5, 0.5], obstacles=[])
    assert ok.success
