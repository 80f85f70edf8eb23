"""Training a whole cascade: the top level first, then a pool of its outputs, then each lower
level in turn, all with the one training loop. Resumable level by level."""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from cdmp.cascade.model import Cascade, CascadeConfig, SamplingConfig
from cdmp.cascade.objectives import LossConfig, LowerObjective, TopObjective
from cdmp.io import atomic_path
from cdmp.learned.data import TrainingData
from cdmp.models.denoiser import LOCAL_FEATURE_WEIGHTS, Denoiser
from cdmp.models.encoders import POINTNET_DEFAULT
from cdmp.training.loop import TrainConfig, _dist, load_init, load_state, pick_device, train


@dataclass
class CascadeTrainConfig:
    levels: int = 2
    steps_per_level: int = 3000
    batch_size: int = 256
    lr: float = 5e-4
    seed: int = 0
    limit: int | None = None  # use only the first rows of the dataset
    pool_problems: int = 2000
    pool_samples: int = 2  # top-level samples per pool problem (each: one noisy + final)
    snapshot_every: int = 0
    checkpoint_every: int = 250
    loss: LossConfig = field(default_factory=LossConfig)
    dims: tuple[int, ...] = (32, 64, 128)
    sample_steps: int = 5
    lower_mode: str = "reference"  # "subgoals": Hierarchical Diffuser's lower level
    top_steps: int | None = None  # steps of the top level (default: steps_per_level)
    # point clouds (panda): obstacle and robot points per observation (MπNets: 4096, 2048;
    # fewer make CPU training affordable)
    scene_points: int = 4096
    robot_points: int = 2048
    pointnet: tuple[int, int, int] = POINTNET_DEFAULT  # PointNet++ centres (two layers), k
    # a cascade checkpoint (``level-k/model.safetensors``) whose weights each level starts
    # from: fine-tuning on new data (another robot model, more scenes); None: from scratch
    init: str | None = None
    precision: str = "auto"  # TrainConfig.precision: bf16/fp16 autocast on CUDA, else fp32
    workers: int | None = None  # TrainConfig.workers: loader processes (None: auto)

    # the sub-sampling steps n_k, lowest level first (``cdmp train --level-steps``); None:
    # the first of :meth:`steps`'s defaults that fits the data
    level_steps: tuple[int, ...] | None = None
    # channels of local image features read at each state (``--local-features``; 2D images)
    local_feat: int = 0

    def steps(self, T: int = 64) -> tuple[int, ...]:
        """Sub-sampling steps n_k per level: ``level_steps`` when given (checked against
        ``T``), else the first that fits ``T`` (each n_k divides it, ``T / n_k`` even): K = 2:
        (1, 8); K = 3: (1, 4, 16) for T = 64, (1, 4, 12) for 48. The top level plans
        ``T / n_K + 1`` states; a lower level k works on windows of ``2 n_{k+1} / n_k + 1``."""
        if self.level_steps is not None:
            return check_level_steps(tuple(self.level_steps), T, self.levels)
        options = {1: [(1,)], 2: [(1, 8), (1, 4)], 3: [(1, 4, 16), (1, 4, 12), (1, 2, 8)]}
        for steps in options[self.levels]:
            if all(T % n == 0 and (n == 1 or (T // n) % 2 == 0) for n in steps):
                return steps
        raise ValueError(f"no {self.levels}-level steps fit T = {T}")


def check_level_steps(steps: tuple[int, ...], T: int, levels: int | None = None) -> tuple:
    """``steps`` (n_1 = 1 < n_2 < ...) if a cascade can sub-sample plans of ``T + 1`` states
    by them, else a ValueError that says which rule fails: each n_k divides the next and
    ``T``, and ``T / n_k`` is even above the lowest level (its windows span two coarse
    steps)."""
    if levels is not None and len(steps) != levels:
        raise ValueError(f"{len(steps)} steps {steps} for a {levels}-level cascade")
    if not steps or steps[0] != 1:
        raise ValueError(f"the lowest level's step must be 1 (every state), got {steps}")
    for lo, hi in zip(steps, steps[1:]):
        if hi <= lo or hi % lo:
            raise ValueError(f"each step must be a multiple of the one below it, got {steps}")
    for n in steps[1:]:
        if T % n or (T // n) % 2:
            raise ValueError(f"step {n} does not fit plans of {T + 1} states: T = {T} must be "
                             f"an even multiple of it")  # fmt: skip
    return steps


def train_config_from_args(a, **overrides) -> CascadeTrainConfig:
    """The ``cdmp train`` options as a config (one place for the cascade and the baselines)."""
    kw = dict(
        levels=getattr(a, "levels", None) or len(getattr(a, "level_steps", None) or (1, 8)),
        steps_per_level=a.steps,
        batch_size=a.batch_size,
        lr=a.lr,
        seed=a.seed,
        limit=a.limit,
        snapshot_every=a.snapshot_every,
        top_steps=getattr(a, "top_steps", None),
        init=getattr(a, "init", None),
        precision=getattr(a, "precision", None) or "auto",
        workers=getattr(a, "workers", None),
    )
    if getattr(a, "level_steps", None):
        kw["level_steps"] = tuple(a.level_steps)
    if getattr(a, "local_features", None):
        kw["local_feat"] = a.local_features
    if getattr(a, "points", None):
        kw["scene_points"], kw["robot_points"] = a.points
    if getattr(a, "pointnet", None):
        kw["pointnet"] = a.pointnet
    loss = {}
    if getattr(a, "collision_hinge", None):
        loss["collision_relative"] = a.collision_hinge == "relative"
    if getattr(a, "augment", None):
        loss["augment"] = a.augment
    if getattr(a, "detour_power", None):
        loss["detour_power"] = a.detour_power
    if loss:
        kw["loss"] = LossConfig(**loss)
    kw.update(overrides)
    return CascadeTrainConfig(**kw)


def cascade_config_for(dataset, tcfg: CascadeTrainConfig) -> CascadeConfig:
    d = dataset.domain
    robot = d.robot()
    t = dataset.column("trajectory").shape[1] - 1 if len(dataset) else 64
    return CascadeConfig(
        steps=tcfg.steps(t),
        T=t,
        state_dim=robot.dof,
        lower=robot.lower.tolist(),
        upper=robot.upper.tolist(),
        robot=robot.name,
        robot_params=(
            {"radius": robot.radius}
            if hasattr(robot, "radius")
            else {"model": robot.model_id}
            if hasattr(robot, "model_id")
            else {}
        ),
        obs="image" if robot.name == "disk2d" else "points",
        n_scene_points=tcfg.scene_points,
        n_robot_points=tcfg.robot_points,
        pointnet=tcfg.pointnet,
        dims=tcfg.dims,
        lower_mode=tcfg.lower_mode,
        local_feat=tcfg.local_feat,
    )


@torch.no_grad()
def build_pool(
    cascade: Cascade,
    data: TrainingData,
    n_problems: int,
    samples: int,
    rng: np.random.Generator,
    batch: int = 128,
) -> dict:
    """Outputs of the pretrained top level on training problems: for each sample one state of
    its reverse process at a random intermediate step (noisy) and its final output (clean).
    -> ``{"rows": (M,), "coarse": (M, H_K, D)}`` (normalised)."""
    rows = rng.choice(len(data), size=min(n_problems, len(data)), replace=False)
    gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
    k = cascade.cfg.levels
    out_rows, out = [], []
    for i in range(0, len(rows), batch):
        r = rows[i : i + batch]
        feats = {k: cascade.models[k].encode_obs(data.obs(r, rng).to(cascade.device))}
        x0 = data.traj[r].to(cascade.device)
        final, trace = cascade.sample_top(
            feats, x0[:, 0], x0[:, -1], samples, gen, intermediates=True
        )
        j = int(rng.integers(0, max(1, len(trace) - 1)))
        noisy = trace[j][1]
        out += [noisy.cpu(), final.cpu()]
        rr = np.repeat(r, samples)
        out_rows += [rr, rr]
    return {"rows": np.concatenate(out_rows), "coarse": torch.cat(out)}


def _pool_index(pool: dict) -> dict:
    by_row: dict[int, list[int]] = {}
    for j, r in enumerate(pool["rows"].tolist()):
        by_row.setdefault(int(r), []).append(j)
    return {"by_row": by_row, "coarse": pool["coarse"]}


def _trained_steps(final: Path) -> int:
    f = final / "config.json"
    if not (final / "model.safetensors").exists() or not f.exists():
        return 0
    return int(json.loads(f.read_text()).get("step", 0))


def _check_resumes_alike(path: Path, cfg: CascadeConfig) -> None:
    """A run folder resumed with other levels or steps than it was started with would load
    its checkpoints into the other shape of cascade (the U-Nets take any horizon), and one
    with another count of local features into other weights: refused, naming the file."""
    if not path.exists():
        return
    from cdmp.io import InputError

    try:
        started = json.loads(path.read_text())["cascade"]
        was = started["steps"]
    except (ValueError, KeyError, TypeError):
        return  # an older or partial record: nothing to compare
    if tuple(was) != tuple(cfg.steps):
        raise InputError(path, f"this run was started with level steps {tuple(was)}, not "
                         f"{tuple(cfg.steps)}: resume it with those, or train into another "
                         "--out", field="--level-steps")  # fmt: skip
    local = started.get("local_feat", 0)
    if local != cfg.local_feat:
        raise InputError(path, f"this run was started with {local} local features, not "
                         f"{cfg.local_feat}: resume it with those, or train into another "
                         "--out", field="--local-features")  # fmt: skip


def train_cascade(
    data_dir: str | os.PathLike,
    out: str | os.PathLike,
    tcfg: CascadeTrainConfig,
    device: str | None = None,
    progress: bool = True,
) -> Cascade:
    """``cdmp train``: trains every level of a cascade into ``out`` (resumable)."""
    from safetensors.torch import load_file, save_file

    from cdmp.data.dataset import ExpertDataset

    out = Path(out)
    dev = pick_device(device)
    ds = ExpertDataset(data_dir)
    ds.check_robot_model()
    try:
        cfg = cascade_config_for(ds, tcfg)
    except ValueError as e:
        from cdmp.io import InputError

        option = "--level-steps" if tcfg.level_steps else "--levels"
        raise InputError(ds.manifest_path, str(e), field=option) from None
    if cfg.local_feat and cfg.obs != "image":
        from cdmp.io import InputError

        raise InputError(ds.manifest_path, f"local image features need 2D images "
                         f"(this dataset: {cfg.robot})", field="--local-features")  # fmt: skip
    if tcfg.loss.augment != "none":
        from cdmp.io import InputError
        from cdmp.learned import symmetry

        try:
            symmetry.check_frame(cfg.lower, cfg.upper, cfg.obs, "--augment")
        except ValueError as e:
            raise InputError(ds.manifest_path, f"{e} (this dataset: {cfg.robot})") from None
    rows = None if tcfg.limit is None else np.arange(min(tcfg.limit, len(ds)))
    data = TrainingData(ds, cfg, rows=rows, states=cfg.T + 1)
    sampling = SamplingConfig(sample_steps=tcfg.sample_steps)
    rank = _dist()[0]  # under DDP only rank 0 writes
    _check_resumes_alike(out / "train" / "config.json", cfg)
    (out / "train").mkdir(parents=True, exist_ok=True)
    if rank == 0:
        (out / "train" / "config.json").write_text(
            json.dumps(
                {
                    "cascade": cfg.to_dict(),
                    "train": asdict(tcfg),
                    "data": str(data_dir),
                    "n_rows": len(data),
                },
                indent=1,
                default=str,
            )
        )
    models: dict[int, Denoiser] = {}
    rng = np.random.default_rng(np.random.SeedSequence([tcfg.seed, 99]))
    pool = None
    for k in range(cfg.levels, 0, -1):
        model = Denoiser(cfg.denoiser_config(k))
        lvl_dir = out / "train" / f"level-{k}"
        final = lvl_dir / "final"
        steps = tcfg.top_steps if (k == cfg.levels and tcfg.top_steps) else tcfg.steps_per_level
        if _trained_steps(final) >= steps:
            model.load_state_dict(load_state(final))
        else:  # new, interrupted, or asked for more steps: go on from the checkpoint
            if k == cfg.levels:
                obj = TopObjective(cfg, data, tcfg.loss)
            else:
                obj = LowerObjective(
                    cfg, data, k, tcfg.loss, _pool_index(pool) if pool is not None else None
                )
            tc = TrainConfig(
                steps=steps,
                batch_size=tcfg.batch_size,
                lr=tcfg.lr,
                seed=tcfg.seed + k,
                snapshot_every=tcfg.snapshot_every,
                checkpoint_every=tcfg.checkpoint_every,
                precision=tcfg.precision,
                workers=tcfg.workers,
            )
            init = None
            if tcfg.init is not None:
                widen = LOCAL_FEATURE_WEIGHTS if tcfg.local_feat else ()
                init = load_init(Path(tcfg.init) / f"level-{k}", model, widen=widen)
            model = train(
                model,
                obj,
                tc,
                lvl_dir,
                model.cfg.to_dict(),
                dev,
                extra={"level": k},
                progress=progress,
                init=init,
            )
        models[k] = model
        if k == cfg.levels and cfg.levels > 1 and cfg.lower_mode == "reference":
            pool_file = out / "train" / "pool.safetensors"
            if pool_file.exists():
                p = load_file(str(pool_file))
                pool = {"rows": p["rows"].numpy(), "coarse": p["coarse"]}
            else:
                part = Cascade(cfg, {k: model}, dev, sampling)
                pool = build_pool(part, data, tcfg.pool_problems, tcfg.pool_samples, rng)
                if rank == 0:
                    with atomic_path(pool_file) as tmp:
                        save_file(
                            {
                                "rows": torch.as_tensor(pool["rows"]),
                                "coarse": pool["coarse"].contiguous(),
                            },
                            str(tmp),
                        )
    cascade = Cascade(cfg, models, dev, sampling)
    if rank == 0:
        cascade.save(out)
    return cascade
