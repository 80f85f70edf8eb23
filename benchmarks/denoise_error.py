"""How far each level's one-step prediction of the clean plan lies from the expert's, by
diffusion step: a model that predicts the clean sample should be most exact at t = 0, where
its input is the clean plan itself. A jump where the training's collision loss starts
(t < ``collision_t_frac`` x ``n_train_steps``) says that loss moves the predictions off the
expert's.

    python benchmarks/denoise_error.py --data /tmp/panda-999 \\
        --checkpoint panda-cascade --checkpoint runs/panda-rel

``--data``: expert plans the checkpoints were not trained on (``cdmp generate``). Prints,
per checkpoint and level, the mean |x0_hat - x0| (normalised units, the inner states)
at each t, on the top level's sub-sampled plans and on the lower level's first and middle
windows (the ends of a plan lie close to the obstacles in cubbies and drawers).
"""

from __future__ import annotations

import argparse

T_SHOWN = (0, 10, 20, 29, 31, 50, 80, 99)


def main(argv=None) -> None:
    import numpy as np
    import torch

    from cdmp.cascade.model import Cascade
    from cdmp.data.dataset import ExpertDataset
    from cdmp.data.hierarchy import densify
    from cdmp.diffusion.samplers import DDIMScheduler
    from cdmp.learned.data import TrainingData
    from cdmp.planning import resolve_checkpoint

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="an expert dataset folder")
    ap.add_argument("--checkpoint", action="append", required=True, help="repeatable")
    ap.add_argument("--num", type=int, default=200, help="plans used (the first N)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    for name in a.checkpoint:
        c = Cascade.load(resolve_checkpoint(name, field="--checkpoint"))
        cfg = c.cfg
        data = TrainingData(ExpertDataset(a.data), cfg, states=cfg.T + 1)
        n = min(len(data), a.num)
        sched = DDIMScheduler(cfg.n_train_steps, cfg.schedule, cfg.prediction, clip=None)
        obs = data.obs(np.arange(n), np.random.default_rng(a.seed))
        plans = data.traj[:n]
        for k in range(cfg.levels, 0, -1):
            model = c.models[k]
            with torch.no_grad():
                feats = model.encode_obs(obs)
            if k == cfg.levels:
                cases = {"plan": (plans[:, :: cfg.steps[-1]], None)}
            else:
                r = cfg.steps[k] // cfg.steps[k - 1]
                w = 2 * r + 1
                mid = (plans.shape[1] - w) // 2
                cases = {}
                for where, s0 in (("first window", 0), ("middle window", mid)):
                    x0 = plans[:, s0 : s0 + w : cfg.steps[k - 1]]
                    cases[where] = (x0, densify(x0[:, [0, r, 2 * r]], r))
            for where, (x0, ref) in cases.items():
                q = torch.cat([x0[:, 0], x0[:, -1]], -1)
                row = []
                for t in T_SHOWN:
                    if t >= cfg.n_train_steps:
                        continue
                    g = torch.Generator().manual_seed(a.seed + 1)
                    tt = torch.full((n,), t, dtype=torch.long)
                    x_t = sched.add_noise(x0, torch.randn(x0.shape, generator=g), tt)
                    x_t[:, 0], x_t[:, -1] = x0[:, 0], x0[:, -1]
                    with torch.no_grad():
                        out = model(x_t, tt, feats, q, ref)
                    row.append(f"t{t} {(out - x0)[:, 1:-1].abs().mean().item():.3f}")
                print(f"{name} level {k} ({where}, {n} plans): {', '.join(row)}")


if __name__ == "__main__":
    main()
