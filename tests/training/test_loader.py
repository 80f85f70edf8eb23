"""The loop's batch loader (workers, per-step streams) and its mixed precision."""

import json

import numpy as np
import pytest
import torch

from cdmp.training.loop import StepBatches, TrainConfig, autocast_dtype, train
from tests.training.test_loop import Line, _model


def _params(model):
    return [p.detach().clone() for p in model.state_dict().values()]


def test_the_batches_are_the_same_whatever_number_of_workers_draws_them(tmp_path):
    cfg = dict(steps=12, batch_size=16, lr=1e-2, warmup=2, log_every=4, checkpoint_every=6)
    here = train(_model(), Line(), TrainConfig(**cfg, workers=0), tmp_path / "a", {},
                 progress=False)  # fmt: skip
    two = train(_model(), Line(), TrainConfig(**cfg, workers=2, prefetch=2), tmp_path / "b", {},
                progress=False)  # fmt: skip
    for a, b in zip(_params(here), _params(two)):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_a_steps_batch_is_a_pure_function_of_the_seed_and_the_step():
    cfg = TrainConfig(steps=10, batch_size=8, seed=3)
    ds = StepBatches(Line(), cfg, 0, 1)
    again = StepBatches(Line(), cfg, 0, 1)
    torch.testing.assert_close(ds[7]["x"], again[7]["x"], rtol=0, atol=0)  # in any order
    assert not torch.equal(ds[7]["x"], ds[6]["x"])
    other = StepBatches(Line(), TrainConfig(steps=10, batch_size=8, seed=4), 0, 1)
    assert not torch.equal(ds[7]["x"], other[7]["x"])
    # a rank's share is its slice of the same global batch
    r1 = StepBatches(Line(), cfg, 1, 2)[7]["x"]
    torch.testing.assert_close(r1, ds[7]["x"][4:], rtol=0, atol=0)


def test_precision_names_and_what_they_mean_on_each_device():
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    assert autocast_dtype("auto", cpu) is None  # fp32 on the CPU unless asked
    assert autocast_dtype("fp32", cuda) is None
    assert autocast_dtype("bf16", cpu) == torch.bfloat16
    assert autocast_dtype("fp16", cuda) == torch.float16
    with pytest.raises(ValueError, match="precision"):
        TrainConfig(precision="half")
    with pytest.raises(ValueError, match="workers"):
        TrainConfig(workers=-1)


def test_loader_workers_share_the_nodes_cores_among_its_ranks(monkeypatch):
    from cdmp.training.loop import loader_workers

    monkeypatch.setattr("os.cpu_count", lambda: 16)
    cuda = torch.device("cuda")
    assert loader_workers(TrainConfig(), torch.device("cpu")) == 0
    assert loader_workers(TrainConfig(), cuda) == 4
    monkeypatch.setenv("LOCAL_WORLD_SIZE", "8")  # 2 cores a rank: one for it, one worker
    assert loader_workers(TrainConfig(), cuda) == 1
    assert loader_workers(TrainConfig(workers=3), cuda) == 3


def test_fp16_scales_its_gradients_and_a_killed_run_resumes_with_the_scale(tmp_path):
    cfg = TrainConfig(steps=20, batch_size=16, lr=1e-2, warmup=2, log_every=5, checkpoint_every=10,
                      precision="fp16")  # fmt: skip
    ref = train(_model(), Line(), cfg, tmp_path / "ref", {}, progress=False)
    train(_model(), Line(), cfg, tmp_path / "run", {}, progress=False, stop_after=13)
    meta = json.loads((tmp_path / "run" / "checkpoint" / "config.json").read_text())
    assert meta["step"] == 10 and meta["scaler"]["scale"] > 0
    again = train(_model(), Line(), cfg, tmp_path / "run", {}, progress=False)
    for a, b in zip(_params(again), _params(ref)):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert all(torch.isfinite(p).all() for p in _params(ref))


@pytest.fixture(scope="module")
def nav2d_tiny(tmp_path_factory):
    from cdmp.data.generate import GenerateConfig, generate

    d = tmp_path_factory.mktemp("nav2d-tiny")
    generate(GenerateConfig(num=16, seed=5, shard_size=16), d, workers=1)
    return d


def _small(**kw):
    from cdmp.cascade.train import CascadeTrainConfig

    return CascadeTrainConfig(steps_per_level=3, batch_size=8, pool_problems=4,
                              dims=(16, 32, 64), scene_points=64, robot_points=32,
                              checkpoint_every=3, **kw)  # fmt: skip


def _losses(run):
    import csv

    return [float(r["loss"]) for f in sorted(run.rglob("log.csv")) for r in csv.DictReader(open(f))]


@pytest.mark.parametrize("domain", ["nav2d", "panda"])
def test_every_objective_trains_under_bf16_autocast(domain, nav2d_tiny, panda_tiny_data, tmp_path):
    """The losses (the collision hinge in fp32 inside, diffusion and point-match losses
    autocast) run in bf16 for the cascade's levels and for mpinets, with finite losses."""
    from cdmp.baselines.mpinets import train_mpinets
    from cdmp.cascade.train import train_cascade

    data = nav2d_tiny if domain == "nav2d" else panda_tiny_data
    train_cascade(data, tmp_path / "cascade", _small(precision="bf16", workers=1),
                  progress=False)  # fmt: skip
    train_mpinets(data, tmp_path / "mpinets", 3, 8, 1e-3, 0, progress=False, points=(64, 32),
                  pointnet=(16, 8, 4), loss_points=32, precision="bf16")  # fmt: skip
    losses = _losses(tmp_path)
    assert len(losses) == 3 and np.isfinite(losses).all()


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("domain", ["nav2d", "panda"])
def test_every_method_trains_on_a_gpu(domain, nav2d_tiny, panda_tiny_data, tmp_path):
    """On CUDA with the defaults (autocast, loader workers, pinned batches): each level of
    the cascade and mpinets take their steps and write their models."""
    from cdmp.baselines.mpinets import train_mpinets
    from cdmp.cascade.train import train_cascade

    data = nav2d_tiny if domain == "nav2d" else panda_tiny_data
    train_cascade(data, tmp_path / "cascade", _small(), device="cuda", progress=False)
    train_mpinets(data, tmp_path / "mpinets", 3, 8, 1e-3, 0, device="cuda", progress=False,
                  points=(64, 32), pointnet=(16, 8, 4), loss_points=32)  # fmt: skip
    assert (tmp_path / "cascade" / "cascade.json").exists()
    assert (tmp_path / "mpinets" / "mpinets.json").exists()
    assert np.isfinite(_losses(tmp_path)).all()
