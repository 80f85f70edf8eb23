import csv
import json

import numpy as np
import torch
from torch import nn

from cdmp.training.loop import TrainConfig, load_state, train


class Line:
    """Fit y = 3x - 1 with noise: a tiny objective for the loop."""

    def batch(self, rng, batch_size):
        x = torch.tensor(rng.uniform(-1, 1, (batch_size, 1)), dtype=torch.float32)
        return {"x": x, "y": 3 * x - 1}

    def loss(self, model, batch, generator):
        noise = 0.01 * torch.randn(batch["y"].shape, generator=generator)
        loss = ((model(batch["x"]) - batch["y"] - noise) ** 2).mean()
        return loss, {"mse": loss.item()}


def _model():
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(1, 16), nn.Tanh(), nn.Linear(16, 1))


def test_loss_goes_down_and_files_are_written(tmp_path):
    cfg = TrainConfig(
        steps=200, batch_size=32, lr=1e-2, warmup=10, log_every=10, checkpoint_every=50
    )
    ema = train(_model(), Line(), cfg, tmp_path, {"kind": "mlp"}, progress=False)
    rows = list(csv.DictReader(open(tmp_path / "log.csv")))
    assert float(rows[-1]["loss"]) < 0.2 * float(rows[0]["loss"])
    meta = json.loads((tmp_path / "final" / "config.json").read_text())
    assert meta["format"] == "cdmp.checkpoint/v1" and meta["model"] == {"kind": "mlp"}
    sd = load_state(tmp_path / "final")
    for k, v in ema.state_dict().items():
        torch.testing.assert_close(sd[k], v)


def test_killed_run_resumes_at_its_step_and_matches_an_unbroken_run(tmp_path):
    cfg = TrainConfig(steps=40, batch_size=16, lr=1e-2, warmup=5, log_every=5, checkpoint_every=10)
    ref = train(_model(), Line(), cfg, tmp_path / "ref", {}, progress=False)
    # "killed" after 27 steps: the last checkpoint is at step 20
    train(_model(), Line(), cfg, tmp_path / "run", {}, progress=False, stop_after=27)
    meta = json.loads((tmp_path / "run" / "checkpoint" / "config.json").read_text())
    assert meta["step"] == 20
    again = train(_model(), Line(), cfg, tmp_path / "run", {}, progress=False)
    for a, b in zip(again.state_dict().values(), ref.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    steps = [int(r["step"]) for r in csv.DictReader(open(tmp_path / "run" / "log.csv"))]
    assert steps == sorted(set(steps)) and steps[-1] == 40
    assert np.all(np.diff(steps) == 5)


def test_init_starts_from_given_weights_and_refuses_another_architecture(tmp_path):
    import pytest

    from cdmp.io import InputError
    from cdmp.training.loop import load_init

    cfg = TrainConfig(steps=100, batch_size=32, lr=1e-2, warmup=10, log_every=10)
    first = train(_model(), Line(), cfg, tmp_path / "a", {}, progress=False)
    fresh = _model()
    init = load_init(tmp_path / "a" / "final", fresh)
    # one step at a tiny learning rate from the given weights stays next to them
    tiny = TrainConfig(steps=1, batch_size=32, lr=1e-9, warmup=1, log_every=1)
    tuned = train(fresh, Line(), tiny, tmp_path / "b", {}, progress=False, init=init)
    for a, b in zip(tuned.state_dict().values(), first.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-6)
    # a resumed run keeps its own checkpoint, not the init
    again = train(_model(), Line(), tiny, tmp_path / "b", {}, progress=False, init=None)
    for a, b in zip(again.state_dict().values(), tuned.state_dict().values()):
        torch.testing.assert_close(a, b)
    wider = nn.Sequential(nn.Linear(1, 32), nn.Tanh(), nn.Linear(32, 1))
    with pytest.raises(InputError, match="do not fit"):
        load_init(tmp_path / "a" / "final", wider)
    with pytest.raises(InputError, match="no weights"):
        load_init(tmp_path / "nothing", wider)


def test_widened_init_starts_as_the_network_it_was(tmp_path):
    """``load_init(widen=LOCAL_FEATURE_WEIGHTS)``: a denoiser given local features starts
    from one without them as the same function (the new input channels at zero, the new
    head its own init); without ``widen``, or where the weights differ elsewhere, the wider
    network is refused."""
    import pytest
    from safetensors.torch import save_file

    from cdmp.io import InputError
    from cdmp.models import Denoiser, DenoiserConfig
    from cdmp.models.denoiser import LOCAL_FEATURE_WEIGHTS
    from cdmp.training.loop import load_init

    torch.manual_seed(0)
    kw = dict(horizon=5, ref_dim=2, obs_dim=16, dims=(8, 16))
    old = Denoiser(DenoiserConfig(**kw)).eval()
    (tmp_path / "old").mkdir()
    save_file(old.state_dict(), str(tmp_path / "old" / "model.safetensors"))
    new = Denoiser(DenoiserConfig(**kw, local=4)).eval()
    with pytest.raises(InputError, match="do not fit"):
        load_init(tmp_path / "old", new)
    new.load_state_dict(load_init(tmp_path / "old", new, widen=LOCAL_FEATURE_WEIGHTS))
    img, x, ref = torch.rand(3, 64, 64), torch.randn(3, 5, 2), torch.randn(3, 5, 2)
    t, q = torch.randint(0, 100, (3,)), torch.randn(3, 4)
    with torch.no_grad():
        want = old(x, t, old.encode_obs(img), q, ref)
        got = new(x, t, new.encode_obs(img), q, ref)
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
    assert new.obs_encoder.local_head.weight.abs().sum() > 0  # its own init, not zeros
    # only where local features add weights: a wider conditioning (another obs_dim) is
    # refused even when widening
    other = Denoiser(DenoiserConfig(**{**kw, "obs_dim": 24}, local=4))
    with pytest.raises(InputError, match="do not fit"):
        load_init(tmp_path / "old", other, widen=LOCAL_FEATURE_WEIGHTS)
