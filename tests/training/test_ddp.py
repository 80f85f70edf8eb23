"""The training loop under DDP (gloo, two CPU processes): two ranks with a global batch take
the steps one process takes with that batch, rank 0 alone writes, and a killed two-rank run
resumes where it stopped."""

import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp
from torch import nn

from cdmp.training.loop import TrainConfig, end_distributed, load_state, train

pytestmark = pytest.mark.skipif(
    not torch.distributed.is_available(), reason="torch built without distributed"
)


class Toy:
    """Linear regression on fixed data, no randomness in the loss: what the ranks compute is
    exactly a split of what one process computes."""

    def __init__(self):
        g = np.random.default_rng(0)
        self.x = torch.tensor(g.normal(size=(64, 4)), dtype=torch.float32)
        self.y = self.x @ torch.tensor([[1.0], [-2.0], [0.5], [3.0]]) + 0.1

    def batch(self, rng, n):
        idx = torch.from_numpy(rng.integers(0, len(self.x), n))
        return {"x": self.x[idx], "y": self.y[idx]}

    def loss(self, model, batch, generator):
        dist = torch.distributed
        world = dist.get_world_size() if dist.is_initialized() else 1
        assert len(batch["x"]) * world == CFG.batch_size  # each rank its share, no more
        loss = ((model(batch["x"]) - batch["y"]) ** 2).mean()
        return loss, {"mse": loss.item()}


CFG = TrainConfig(steps=6, batch_size=8, lr=0.05, warmup=1, log_every=1, checkpoint_every=1)


def _model() -> nn.Module:
    torch.manual_seed(0)
    return nn.Linear(4, 1)


def _rank(rank, world, store, out, stop_after):
    # the rendezvous in a file, outside every rank (as torchrun's agent holds it): a rank-0
    # store would vanish with rank 0 while rank 1 may still be leaving the group
    init = f"file://{store}"
    torch.distributed.init_process_group("gloo", init, rank=rank, world_size=world)
    train(_model(), Toy(), CFG, out, {}, torch.device("cpu"), progress=False,
          stop_after=stop_after)  # fmt: skip
    end_distributed()  # not on failure: a failing rank leaves at once, spawn stops the other


def _ddp(out, stop_after=None):
    store = Path(tempfile.mkdtemp()) / "store"  # fresh for each group
    mp.spawn(_rank, args=(2, str(store), str(out), stop_after), nprocs=2, join=True)


def _final(out):
    return load_state(out / "final")


def test_two_ranks_take_the_steps_of_one_process(tmp_path):
    train(_model(), Toy(), CFG, tmp_path / "one", {}, torch.device("cpu"), progress=False)
    _ddp(tmp_path / "two")
    one, two = _final(tmp_path / "one"), _final(tmp_path / "two")
    for k in one:
        torch.testing.assert_close(two[k], one[k], rtol=0, atol=1e-6)
    assert (tmp_path / "two" / "log.csv").read_text().count("\n") == CFG.steps + 1  # rank 0


def test_a_killed_two_rank_run_resumes(tmp_path):
    _ddp(tmp_path / "run", stop_after=3)  # as if killed after step 3
    assert not (tmp_path / "run" / "final").exists()
    _ddp(tmp_path / "run")
    train(_model(), Toy(), CFG, tmp_path / "one", {}, torch.device("cpu"), progress=False)
    one, two = _final(tmp_path / "one"), _final(tmp_path / "run")
    for k in one:
        torch.testing.assert_close(two[k], one[k], rtol=0, atol=1e-6)


class Failing(Toy):
    """Rank 1 fails at its third step, while rank 0 goes on into the next all-reduce."""

    def loss(self, model, batch, generator):
        self.calls = getattr(self, "calls", 0) + 1
        if torch.distributed.get_rank() == 1 and self.calls == 3:
            raise RuntimeError("rank 1 fails")
        return super().loss(model, batch, generator)


def _failing_rank(rank, world, store, out):
    torch.distributed.init_process_group("gloo", f"file://{store}", rank=rank, world_size=world)
    train(_model(), Failing(), CFG, out, {}, torch.device("cpu"), progress=False)
    end_distributed()


@pytest.mark.timeout(120)
def test_a_failing_rank_ends_the_run_instead_of_hanging(tmp_path):
    store = Path(tempfile.mkdtemp()) / "store"
    # whichever rank's end spawn sees first is reported: rank 1's error, or rank 0's, whose
    # all-reduce lost its peer; either way the run ends (the timeout catches a hang)
    with pytest.raises(Exception):  # noqa: B017
        mp.spawn(_failing_rank, args=(2, str(store), str(tmp_path / "run")), nprocs=2, join=True)
    assert not (tmp_path / "run" / "final").exists()
