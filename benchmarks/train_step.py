"""What one training step costs, on whatever device is here: the Panda cascade's two levels and
mpinets at MπNets' scale (4096 obstacle + 2048 robot points, the default PointNet++), for each
precision and number of loader workers asked; and whether the loader keeps up (the time to
draw one batch on one core beside the step's).

    python benchmarks/train_step.py                       # fp32 (and autocast on CUDA), 0 workers
    python benchmarks/train_step.py --workers 0,4 --precision fp32,bf16 --steps 30

Prints, per method and setting: ms per step (median of the timed steps, the first ones left
out as warm-up), steps/s, the batch-draw time, peak GPU memory, and the ratio to the first
setting of the same method (the baseline of this run). ``--json F`` writes the rows.
The figures feed the recipe at the paper's scale in docs/scaling.md.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import tempfile
import time
from pathlib import Path


def _ints(s: str) -> list[int]:
    return [int(v) for v in s.split(",")]


def _data(a) -> Path:
    """``--data``, or a small panda-mixed dataset made here (a pure function of its seed)."""
    if a.data:
        return Path(a.data)
    from cdmp.data.generate import GenerateConfig, generate

    d = Path(tempfile.mkdtemp(prefix="cdmp-train-step-"))
    t0 = time.perf_counter()
    generate(GenerateConfig(domain="panda-mixed", num=a.plans, seed=7, shard_size=a.plans), d)
    print(f"made {a.plans} panda-mixed plans in {time.perf_counter() - t0:.0f} s ({d})")
    return d


def _step_times(run: Path, warmup: int) -> list[float]:
    rows = [r for f in sorted(run.rglob("log.csv")) for r in csv.DictReader(open(f))]
    t = [float(r["time_s"]) for r in rows]
    return [b - a for a, b in zip(t[warmup:], t[warmup + 1 :])]


def _draw_ms(objective, batch_size: int, n: int = 3) -> float:
    import numpy as np

    rng = np.random.default_rng(0)
    objective.batch(rng, batch_size)  # warm-up (numba, caches)
    t0 = time.perf_counter()
    for _ in range(n):
        objective.batch(rng, batch_size)
    return 1e3 * (time.perf_counter() - t0) / n


def main() -> None:
    import torch

    from cdmp.baselines.mpinets import MPiNetsObjective, MPiNetsPolicy, mpinets_config_for
    from cdmp.cascade.objectives import LowerObjective, TopObjective
    from cdmp.cascade.train import CascadeTrainConfig, cascade_config_for
    from cdmp.data.dataset import ExpertDataset
    from cdmp.learned.data import TrainingData
    from cdmp.models.denoiser import Denoiser
    from cdmp.training.loop import TrainConfig, autocast_dtype, pick_device, train

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=None, help="a panda `cdmp generate` folder")
    ap.add_argument("--plans", type=int, default=32, help="plans to make when --data is not given")
    ap.add_argument("--steps", type=int, default=12, help="steps per setting (3 are warm-up)")
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--points", type=_ints, default=[4096, 2048])
    ap.add_argument("--pointnet", type=_ints, default=None, help="C1,C2,K (default 256,64,32)")
    ap.add_argument("--precision", default=None, help="e.g. fp32,bf16 (default fp32[,auto])")
    ap.add_argument("--workers", type=_ints, default=[0])
    ap.add_argument("--methods", default="top,lower,mpinets")
    ap.add_argument("--device", default=None)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    if a.steps < 5:
        ap.error("--steps must be at least 5 (3 are warm-up, the rest timed)")
    dev = pick_device(a.device)
    precisions = (a.precision or ("fp32,auto" if dev.type == "cuda" else "fp32")).split(",")
    ds = ExpertDataset(_data(a))
    net = {"pointnet": tuple(a.pointnet)} if a.pointnet else {}
    tcfg = CascadeTrainConfig(scene_points=a.points[0], robot_points=a.points[1], **net)
    ccfg = cascade_config_for(ds, tcfg)
    data = TrainingData(ds, ccfg, states=ccfg.T + 1)
    mcfg = mpinets_config_for(ds, tuple(a.points), tcfg.pointnet)  # as `cdmp train` has it
    mdata = TrainingData(ds, mcfg, states=ccfg.T + 1)

    def make(method):
        if method == "top":
            m = Denoiser(ccfg.denoiser_config(ccfg.levels))
            return m, TopObjective(ccfg, data), m.cfg.to_dict()
        if method == "lower":
            m = Denoiser(ccfg.denoiser_config(1))
            return m, LowerObjective(ccfg, data, 1), m.cfg.to_dict()
        m = MPiNetsPolicy(mcfg)
        return m, MPiNetsObjective(mcfg, mdata), mcfg.to_dict()

    print(f"device {dev}, torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"batch {a.batch_size}, points {a.points[0]} + {a.points[1]}, "
          f"{len(ds)} plans")  # fmt: skip
    rows = []
    for method in a.methods.split(","):
        base = None
        for prec in precisions:
            for w in a.workers:
                model, obj, mc = make(method)
                draw = _draw_ms(obj, a.batch_size)
                if dev.type == "cuda":
                    torch.cuda.reset_peak_memory_stats()
                cfg = TrainConfig(steps=a.steps, batch_size=a.batch_size, warmup=1, log_every=1,
                                  checkpoint_every=10**9, precision=prec, workers=w)  # fmt: skip
                with tempfile.TemporaryDirectory() as out:
                    train(model, obj, cfg, out, mc, dev, progress=False)
                    dt = _step_times(Path(out), 3)
                ms = 1e3 * statistics.median(dt)
                base = base or ms
                amp = autocast_dtype(prec, dev)
                row = {
                    "method": method,
                    "precision": "fp32" if amp is None else str(amp).removeprefix("torch."),
                    "workers": w,
                    "ms_per_step": round(ms, 1),
                    "steps_per_s": round(1e3 / ms, 2),
                    "draw_ms_per_batch": round(draw, 1),
                    "peak_gpu_gib": round(torch.cuda.max_memory_allocated() / 2**30, 2)
                    if dev.type == "cuda"
                    else None,
                    "vs_first": round(base / ms, 2),
                    "params_m": round(sum(p.numel() for p in model.parameters()) / 1e6, 2),
                }
                rows.append(row)
                print("  ".join(f"{k} {v}" for k, v in row.items()), flush=True)
    if a.json:
        from cdmp.io import atomic_write_text

        atomic_write_text(a.json, json.dumps({"device": str(dev), "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
