"""``cdmp train --method diffuser|hdiffuser|mpinets``: the learned baselines, on the same data
and the same training loop as the cascade."""

from __future__ import annotations

import shutil
import time
from pathlib import Path


def train_baseline(a) -> int:
    from cdmp.cascade.train import train_cascade, train_config_from_args
    from cdmp.io import InputError

    t0 = time.perf_counter()
    if a.method == "diffuser":
        # one diffusion model over the whole plan (T + 1 states), no hierarchy
        tcfg = train_config_from_args(a, levels=1, top_steps=None)
        train_cascade(a.data, a.out, tcfg, device=a.device)
    elif a.method == "hdiffuser":
        # two levels trained independently; the lower one sees only the two sub-goals
        if getattr(a, "reuse_top", None):
            src = Path(a.reuse_top) / "train" / "level-2"
            if not (src / "final" / "model.safetensors").exists():
                raise InputError(src, "no trained top level to reuse", field="--reuse-top")
            dst = Path(a.out) / "train" / "level-2"
            from cdmp.training.loop import _dist

            if not dst.exists() and _dist()[0] == 0:
                shutil.copytree(src, dst)
            if _dist()[1] > 1:
                import torch

                torch.distributed.barrier()  # the other ranks wait for the copy
        tcfg = train_config_from_args(a, levels=2, lower_mode="subgoals")
        train_cascade(a.data, a.out, tcfg, device=a.device)
    elif a.method == "mpinets":
        from cdmp.baselines.mpinets import train_mpinets

        if getattr(a, "augment", "none") != "none":
            raise InputError(None, "mpinets trains on the maps as drawn", field="--augment")
        if getattr(a, "level_steps", None):
            raise InputError(None, "mpinets has no levels", field="--level-steps")
        if getattr(a, "detour_power", 0.0):
            raise InputError(None, "mpinets draws its problems alike", field="--detour-power")
        if getattr(a, "local_features", 0):
            raise InputError(None, "mpinets reads the whole map only", field="--local-features")
        from cdmp.models import encoders

        train_mpinets(
            a.data,
            a.out,
            a.steps,
            a.batch_size,
            a.lr,
            a.seed,
            a.limit,
            a.device,
            a.snapshot_every,
            points=getattr(a, "points", None) or (4096, 2048),
            pointnet=getattr(a, "pointnet", None) or encoders.POINTNET_DEFAULT,
            init=getattr(a, "init", None),
            loss_points=getattr(a, "loss_points", None) or 1024,
            precision=getattr(a, "precision", None) or "auto",
            workers=getattr(a, "workers", None),
        )
    else:
        raise InputError(
            None,
            f"unknown method {a.method!r} (cascade, diffuser, hdiffuser, mpinets)",
            field="--method",
        )
    print(f"trained {a.method} into {a.out} in {time.perf_counter() - t0:.0f} s")
    return 0
