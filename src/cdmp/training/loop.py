"""The one training loop, for every cascade level and every learned baseline.

AdamW, EMA, warm-up + cosine learning rate, gradient clipping, a progress bar with the loss,
a CSV log, checkpoints (``config.json`` + ``model.safetensors`` + ``ema.safetensors`` +
optimiser state, no pickles) and resume after a kill. Data-parallel under ``torchrun``
(gloo on CPUs, NCCL on GPUs): every rank draws the same global batch and trains on its
share, gradients averaged over ranks each step, only rank 0 writes; N ranks take the steps
one process takes with the same batch size (tested).

An *objective* is anything with ``batch(rng, batch_size) -> dict`` and
``loss(model, batch, generator) -> (loss, {name: float})``, and optionally ``to(device)``
(the tensors its loss reads, moved once to the model's device). ``batch`` runs on the CPU,
in loader workers when ``TrainConfig.workers`` > 0; ``loss`` runs on the model's device.

The batch of step ``s`` is drawn from its own stream, ``SeedSequence([seed, 2, s])``: a pure
function of the seed and the step, so that any number of loader workers (or none) draw the
same bytes, and a resumed run draws what the killed one would have. On CUDA the loss runs
under autocast (``precision``: bf16 where the GPU has it, else fp16 with a gradient scaler);
on the CPU in fp32 unless asked.
"""

from __future__ import annotations

import copy
import csv
import json
import math
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

CHECKPOINT_FORMAT = "cdmp.checkpoint/v1"


class Objective(Protocol):
    def batch(self, rng: np.random.Generator, batch_size: int) -> dict[str, Any]: ...

    def loss(
        self, model: nn.Module, batch: dict[str, Any], generator: torch.Generator
    ) -> tuple[torch.Tensor, dict[str, float]]: ...


@dataclass
class TrainConfig:
    steps: int = 2000
    batch_size: int = 256
    lr: float = 3e-4
    weight_decay: float = 1e-4
    warmup: int = 100
    ema_decay: float = 0.995
    grad_clip: float = 1.0
    log_every: int = 25
    checkpoint_every: int = 250
    snapshot_every: int = 0  # keep EMA snapshots (learning curves); 0: none
    seed: int = 0
    # "auto": bf16 autocast on a GPU that has it (fp16 + gradient scaling on one that does
    # not), fp32 on the CPU; or "fp32", "bf16", "fp16" as asked
    precision: str = "auto"
    # processes drawing batches ahead of the model (pinned memory on CUDA); None: auto
    # (on CUDA up to 4, leaving a core to the main process; on the CPU 0: the main process
    # draws them, as the cores are the model's)
    workers: int | None = None
    prefetch: int = 4  # batches each worker draws ahead

    def __post_init__(self):
        if self.steps <= 0 or self.batch_size <= 0:
            raise ValueError("steps and batch_size must be > 0")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, "
                             f"got {self.precision!r}")  # fmt: skip
        if self.workers is not None and self.workers < 0:
            raise ValueError("workers must be >= 0")


PRECISIONS = ("auto", "fp32", "bf16", "fp16")


def autocast_dtype(precision: str, device: torch.device) -> torch.dtype | None:
    """The dtype the loss runs in under autocast, None for fp32 (no autocast)."""
    if precision == "auto":
        if device.type != "cuda":
            return None
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    return {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}[precision]


def loader_workers(cfg: TrainConfig, device: torch.device) -> int:
    """``cfg.workers``, or on CUDA up to 4, from this rank's share of the node's cores
    (torchrun's ``LOCAL_WORLD_SIZE`` ranks share them), one left to the rank itself."""
    if cfg.workers is not None:
        return cfg.workers
    if device.type != "cuda":
        return 0
    cores = (os.cpu_count() or 1) // max(1, int(os.environ.get("LOCAL_WORLD_SIZE", "1")))
    return max(0, min(4, cores - 1))


def step_rng(seed: int, step: int) -> np.random.Generator:
    """The stream that draws step ``step``'s batch (a pure function of both)."""
    return np.random.default_rng(np.random.SeedSequence([seed, 2, step]))


class StepBatches(torch.utils.data.Dataset):
    """Item ``s``: rank ``rank``'s share of the global batch of step ``s``, drawn on the CPU
    (in a loader worker or in the main process: the same bytes)."""

    def __init__(self, objective: Objective, cfg: TrainConfig, rank: int, world: int):
        self.objective, self.cfg, self.rank, self.world = objective, cfg, rank, world

    def __len__(self) -> int:
        return self.cfg.steps

    def __getitem__(self, step: int) -> dict[str, Any]:
        b = self.objective.batch(step_rng(self.cfg.seed, int(step)), self.cfg.batch_size)
        return shard_batch(b, self.rank, self.world)


def _as_is(batch):
    return batch


def batch_loader(
    objective: Objective, cfg: TrainConfig, start: int, rank: int, world: int,
    device: torch.device,
) -> torch.utils.data.DataLoader:  # fmt: skip
    """Batches of steps ``start, ..., cfg.steps - 1`` in order, drawn by
    :func:`loader_workers` processes ahead of the model, pinned for the copy on CUDA."""
    import multiprocessing as mp
    import sys

    workers = loader_workers(cfg, device)
    # forked workers share the dataset in memory and never touch the GPU; a spawned or
    # forkserver worker would be sent a copy of it (and of the loss's GPU tensors)
    fork = workers and sys.platform == "linux" and "fork" in mp.get_all_start_methods()
    return torch.utils.data.DataLoader(
        StepBatches(objective, cfg, rank, world),
        batch_size=None,
        sampler=range(start, cfg.steps),
        num_workers=workers,
        collate_fn=_as_is,
        pin_memory=device.type == "cuda",
        prefetch_factor=cfg.prefetch if workers else None,
        multiprocessing_context="fork" if fork else None,
    )


def pick_device(requested: str | None = None) -> torch.device:
    """CUDA when present (or as asked), else CPU."""
    if requested:
        return torch.device(requested)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def _dist():
    """(rank, world size); DDP only when torchrun set it up."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def maybe_init_distributed() -> tuple[int, int]:
    """Under ``torchrun`` (``WORLD_SIZE`` > 1 in the environment): join the process group
    (NCCL on GPUs, gloo on CPUs) once -> ``(rank, world size)``."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and torch.distributed.is_available() and not torch.distributed.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        torch.distributed.init_process_group(backend)
        if backend == "nccl":
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    return _dist()


def end_distributed() -> None:
    """Leave the process group, once every rank has got here: a rank that tears its
    connections down while another is still in a collective or in its own teardown makes
    gloo abort that rank (SIGABRT at exit), so all ranks meet at a barrier first. Call it
    after success only: a rank that failed must leave at once (the launcher then stops the
    others), not wait at a barrier the others never reach."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        torch.distributed.barrier()
        torch.distributed.destroy_process_group()


def shard_batch(batch: dict[str, Any], rank: int, world: int) -> dict[str, Any]:
    """Rank ``rank``'s part of a global batch: every tensor or array cut into ``world``
    contiguous, equal chunks along its first axis (rows that belong together, like the
    samples of one observation, stay together when the counts divide)."""
    if world == 1:
        return batch
    out = {}
    for k, v in batch.items():
        if torch.is_tensor(v) or isinstance(v, np.ndarray):
            n = v.shape[0]
            if n % world:
                raise ValueError(f"batch field {k!r} has {n} rows, not divisible by {world}")
            out[k] = v[rank * n // world : (rank + 1) * n // world]
        else:
            out[k] = v
    return out


class EMA:
    """Exponential moving average of a model's parameters (and buffers copied)."""

    def __init__(self, model: nn.Module, decay: float):
        self.decay = decay
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, model: nn.Module, step: int) -> None:
        d = min(self.decay, (1 + step) / (10 + step))  # short warm-up of the average
        for e, p in zip(self.model.parameters(), model.parameters()):
            e.mul_(d).add_(p.detach(), alpha=1 - d)
        for e, b in zip(self.model.buffers(), model.buffers()):
            e.copy_(b)


def lr_at(cfg: TrainConfig, step: int) -> float:
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    p = (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup)
    return cfg.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(1.0, p))))


# ---------------------------------------------------------------------------------------------
# checkpoints: safetensors + JSON, written to a temporary folder and renamed
# ---------------------------------------------------------------------------------------------


def _flatten_optimizer(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    sd = opt.state_dict()
    tensors, meta = {}, {"param_groups": sd["param_groups"], "state": {}}
    for pid, st in sd["state"].items():
        meta["state"][str(pid)] = {}
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"{pid}.{k}"] = v.detach().cpu().contiguous()
                meta["state"][str(pid)][k] = "tensor"
            else:
                meta["state"][str(pid)][k] = v
    return tensors, meta


def _unflatten_optimizer(opt: torch.optim.Optimizer, tensors: dict, meta: dict) -> None:
    state = {}
    for pid, st in meta["state"].items():
        state[int(pid)] = {
            k: (tensors[f"{pid}.{k}"] if v == "tensor" else v) for k, v in st.items()
        }
    opt.load_state_dict({"param_groups": meta["param_groups"], "state": state})


def save_model(path: str | os.PathLike, model: nn.Module, config: dict, **extra) -> None:
    """A model folder: ``config.json`` + ``model.safetensors`` (atomic)."""
    from safetensors.torch import save_file

    path = Path(path)
    tmp = _fresh_tmp(path)
    save_file(_tensors(model), tmp / "model.safetensors")
    (tmp / "config.json").write_text(
        json.dumps({"format": CHECKPOINT_FORMAT, "model": config, **extra}, indent=1)
    )
    _swap(tmp, path)


def _fresh_tmp(path: Path) -> Path:
    """An empty temporary folder beside ``path``; :func:`_swap` then renames it into place."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    return tmp


def _tensors(model: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}


def _swap(tmp: Path, path: Path) -> None:
    from cdmp.io import usual_mode

    for f in tmp.iterdir():  # safetensors writes 0600
        if f.is_file():
            usual_mode(f)
    old = path.with_name(f".{path.name}.old{os.getpid()}")
    if path.exists():
        os.replace(path, old)
    os.replace(tmp, path)
    if old.exists():
        shutil.rmtree(old)


def load_state(path: str | os.PathLike, file: str = "model.safetensors") -> dict:
    from safetensors.torch import load_file

    return load_file(str(Path(path) / file))


def load_init(
    path: str | os.PathLike,
    model: nn.Module,
    file: str = "model.safetensors",
    widen: tuple[str, ...] = (),
) -> dict:
    """The weights at ``path/file`` to start ``model``'s training from (``cdmp train --init``),
    refused with the file named when they do not fit ``model`` (another architecture).

    ``widen``: key prefixes under which ``model`` may have more than the weights hold: a
    tensor there that the file lacks keeps ``model``'s own initial values, and one with more
    input channels (dim 1) than the file's takes the file's in its leading channels and zeros
    in the new ones, so that the network starts as the function it was (new inputs appended
    after the old). Anything else that does not fit is refused as before."""
    from cdmp.io import InputError

    f = Path(path) / file
    if not f.exists():
        raise InputError(f, "no weights to start from", field="--init")
    state = load_state(path, file)
    want = model.state_dict()
    if widen:
        state = _widened(state, want, widen)
    misfit = sorted(set(want) ^ set(state)) or [
        k for k in want if tuple(want[k].shape) != tuple(state[k].shape)
    ]
    if misfit:
        raise InputError(f, f"these weights do not fit the model trained here ({misfit[0]}: "
                         f"{len(misfit)} tensors missing, extra or of another shape)",
                         field="--init")  # fmt: skip
    return state


def _widened(state: dict, want: dict, prefixes: tuple[str, ...]) -> dict:
    """``state`` made to fit ``want`` under ``prefixes`` by :func:`load_init`'s ``widen``
    rule; what does not fit that rule is left as it is (and refused by the caller)."""
    out = dict(state)
    for k, w in want.items():
        if not k.startswith(prefixes):
            continue
        if k not in state:
            out[k] = w.clone()
            continue
        v = state[k]
        if v.dim() >= 2 and v.shape[0] == w.shape[0] and v.shape[2:] == w.shape[2:]:
            if v.shape[1] < w.shape[1]:
                wide = torch.zeros_like(w)
                wide[:, : v.shape[1]] = v
                out[k] = wide
    return out


def _average_gradients(model: nn.Module, world: int) -> None:
    """Data parallelism: each rank's gradients replaced by the mean over ranks (one
    all-reduce of one flat buffer), what DDP does; done after the backward pass rather than
    by wrapping the model, since objectives call its encoders directly."""
    params = [p for p in model.parameters() if p.requires_grad]
    grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
    flat = torch.cat([g.reshape(-1) for g in grads])
    torch.distributed.all_reduce(flat)
    flat /= world
    k = 0
    for p, g in zip(params, grads):
        n = g.numel()
        p.grad = flat[k : k + n].view_as(g).clone()
        k += n


def _gather_generators(gen: torch.Generator, world: int) -> dict[str, torch.Tensor]:
    """Every rank's torch stream, for rank 0's checkpoint: ``{"torch_rng_r": state}`` (and
    ``"torch_rng"``: rank 0's, as one process writes it)."""
    states = [gen.get_state()]
    if world > 1:
        states = [None] * world
        torch.distributed.all_gather_object(states, gen.get_state())
    out = {f"torch_rng_{r}": st.contiguous() for r, st in enumerate(states)}
    out["torch_rng"] = states[0].clone()  # safetensors refuses two names for one tensor
    return out


def _save_checkpoint(
    path: Path,
    model,
    ema: EMA,
    opt,
    step: int,
    model_config: dict,
    cfg: TrainConfig,
    gens: dict[str, torch.Tensor],
    extra: dict,
) -> None:
    from safetensors.torch import save_file

    tmp = _fresh_tmp(path)
    save_file(_tensors(model), tmp / "model.safetensors")
    save_file(_tensors(ema.model), tmp / "ema.safetensors")
    ot, om = _flatten_optimizer(opt)
    save_file(ot, tmp / "optimizer.safetensors")
    save_file(gens, tmp / "rng.safetensors")
    (tmp / "config.json").write_text(
        json.dumps(
            {
                "format": CHECKPOINT_FORMAT,
                "model": model_config,
                "train": asdict(cfg),
                "step": step,  # also where the batch streams go on (step_rng)
                "optimizer": om,
                **extra,
            },
            indent=1,
            default=str,
        )
    )
    _swap(tmp, path)


def train(
    model: nn.Module,
    objective: Objective,
    cfg: TrainConfig,
    out: str | os.PathLike,
    model_config: dict,
    device: torch.device | None = None,
    extra: dict | None = None,
    on_snapshot: Callable[[int, nn.Module], None] | None = None,
    progress: bool = True,
    stop_after: int | None = None,
    init: dict[str, torch.Tensor] | None = None,
) -> nn.Module:
    """Train ``model`` on ``objective``; returns the EMA model. Resumes from ``out/checkpoint``
    when one exists; otherwise starts from ``init`` (weights, :func:`load_init`) when given
    (fine-tuning), else from the model as it is. Writes ``out/log.csv``, ``out/checkpoint/``
    and, at the end, ``out/final/`` (the EMA weights as ``config.json`` +
    ``model.safetensors``).

    ``stop_after``: stop (as if killed) after this many steps in this call; for tests.
    """
    out = Path(out)
    rank, world = _dist()
    device = device or pick_device()
    model.to(device)
    if hasattr(objective, "to"):
        objective.to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    ema = EMA(model, cfg.ema_decay)
    amp = autocast_dtype(cfg.precision, device)
    scaler = torch.amp.GradScaler(device.type, enabled=amp == torch.float16)
    # every rank draws the same global batch (step_rng) and trains on its part, so N ranks
    # take the steps one process takes with the same batch size; the torch stream (noise,
    # diffusion steps) is each rank's own
    if cfg.batch_size % world:
        raise ValueError(f"batch size {cfg.batch_size} is not divisible by {world} ranks")
    # the torch stream's seed (the batches have theirs: step_rng)
    first = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0])).integers(2**62)
    gen = torch.Generator().manual_seed(int(first) + rank)
    step = 0
    ck = out / "checkpoint"
    if (ck / "config.json").exists():
        meta = json.loads((ck / "config.json").read_text())
        model.load_state_dict(load_state(ck, "model.safetensors"))
        ema.model.load_state_dict(load_state(ck, "ema.safetensors"))
        _unflatten_optimizer(opt, load_state(ck, "optimizer.safetensors"), meta["optimizer"])
        gens = load_state(ck, "rng.safetensors")
        gen.set_state(gens.get(f"torch_rng_{rank}", gens["torch_rng"]))
        if meta.get("scaler") and scaler.is_enabled():
            scaler.load_state_dict(meta["scaler"])
        step = int(meta["step"])
    elif init is not None:
        model.load_state_dict(init)
        ema.model.load_state_dict(init)
    if world > 1:  # every rank starts from rank 0's weights (as DDP does)
        for t in [*model.parameters(), *model.buffers()]:
            torch.distributed.broadcast(t.data, 0)
    workers = loader_workers(cfg, device)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        _trim_log(out / "log.csv", step)
        if world > 1 or workers or amp is not None:
            print(f"train {out.name}: {world} rank(s) x {cfg.batch_size // world} = effective "
                  f"batch {cfg.batch_size}; {device.type}, "
                  f"{'fp32' if amp is None else str(amp).removeprefix('torch.')}, "
                  f"{workers} loader worker(s)", flush=True)  # fmt: skip
    bar = None
    if progress and rank == 0:
        from tqdm import tqdm

        bar = tqdm(
            total=cfg.steps,
            initial=step,
            desc=f"train {out.name}",
            dynamic_ncols=True,
            leave=False,
            disable=None if not os.environ.get("CDMP_PROGRESS") else False,
        )
    t0 = time.time()
    done_here = 0
    model.train()
    batches = iter(batch_loader(objective, cfg, step, rank, world, device))
    while step < cfg.steps:
        batch = next(batches)
        batch = {
            k: (v.to(device, non_blocking=True) if torch.is_tensor(v) else v)
            for k, v in batch.items()
        }
        for g in opt.param_groups:
            g["lr"] = lr_at(cfg, step)
        with torch.autocast(device.type, dtype=amp or torch.float32, enabled=amp is not None):
            loss, logs = objective.loss(model, batch, gen)
        opt.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        if world > 1:
            _average_gradients(model, world)
        scaler.unscale_(opt)
        gnorm = torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        scaler.step(opt)
        scaler.update()
        ema.update(model, step)
        step += 1
        done_here += 1
        if rank == 0:
            if bar is not None:
                bar.update()
                bar.set_postfix(loss=f"{loss.item():.4f}")
            if step % cfg.log_every == 0 or step == cfg.steps:
                _log(
                    out / "log.csv",
                    {
                        "step": step,
                        "loss": loss.item(),
                        "lr": lr_at(cfg, step),
                        "grad_norm": float(gnorm),
                        "time_s": time.time() - t0,
                        **logs,
                    },
                )
            if cfg.snapshot_every and step % cfg.snapshot_every == 0:
                save_model(
                    out / "snapshots" / f"step-{step:07d}", ema.model, model_config, step=step
                )
                if on_snapshot:
                    on_snapshot(step, ema.model)
        if step % cfg.checkpoint_every == 0 or step == cfg.steps:
            gens = _gather_generators(gen, world)
            if rank == 0:
                more = {"scaler": scaler.state_dict()} if scaler.is_enabled() else {}
                _save_checkpoint(
                    ck, model, ema, opt, step, model_config, cfg, gens, {**(extra or {}), **more}
                )
            if world > 1:
                torch.distributed.barrier()  # a resumed rank reads what rank 0 wrote
        if stop_after is not None and done_here >= stop_after:
            break
    del batches  # stops the loader's workers
    if bar is not None:
        bar.close()
    if rank == 0 and step >= cfg.steps:
        save_model(out / "final", ema.model, model_config, step=step, **(extra or {}))
    return ema.model


def _log(path: Path, row: dict) -> None:
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(row))
        if new:
            w.writeheader()
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})


def _trim_log(path: Path, step: int) -> None:
    """After a resume, drop log rows newer than the checkpoint (they will be redone)."""
    if not path.exists():
        return
    with open(path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    keep = [r for r in rows if int(r["step"]) <= step]
    if len(keep) != len(rows):
        from cdmp.io import atomic_path

        with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(keep)
