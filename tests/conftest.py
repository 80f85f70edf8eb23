import numpy as np
import pytest

from cdmp.types import Box2D, Circle


@pytest.fixture(autouse=True)
def _seeded_torch():
    """A test that draws from torch's global stream draws the same numbers on every run (no
    test may pass or fail by the luck of an unseeded draw)."""
    import torch

    torch.manual_seed(0)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def random_scene(rng, n=8):
    obs = []
    for _ in range(n):
        c = tuple(rng.uniform(-0.8, 0.8, 2).tolist())
        if rng.random() < 0.5:
            obs.append(Circle(c, float(rng.uniform(0.04, 0.25))))
        else:
            obs.append(
                Box2D(c, tuple(rng.uniform(0.05, 0.5, 2).tolist()), float(rng.uniform(0, np.pi)))
            )
    return obs


@pytest.fixture(scope="session")
def panda_tiny_data(tmp_path_factory):
    """Eight expert plans in tabletop scenes (shared by the Panda training tests)."""
    from cdmp.data.generate import GenerateConfig, generate

    d = tmp_path_factory.mktemp("panda-tiny")
    generate(GenerateConfig(domain="panda-tabletop", num=8, seed=1, shard_size=8), d, workers=1)
    return d


@pytest.fixture
def expert_configs(monkeypatch):
    """Every :class:`~cdmp.experts.ompl_planner.ExpertConfig` an ``OMPLExpert`` is made with
    while the test runs (None for a default one), in order: what a planner asked OMPL for."""
    import cdmp.experts.ompl_planner as op

    made = []
    real = op.OMPLExpert.__init__

    def spy(self, robot, cfg=None):
        made.append(cfg)
        real(self, robot, cfg)

    monkeypatch.setattr(op.OMPLExpert, "__init__", spy)
    return made
