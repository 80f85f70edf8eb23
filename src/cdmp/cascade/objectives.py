"""Training objectives of the cascade's levels (for the one training loop).

* Top level: the expert plan sub-sampled every ``n_K`` states from a random start offset.
* Lower levels: windows of the expert plan; the reference channels are the three states of
  the level above, densified, either noise-augmented ground truth or (when a pool is given)
  intermediate/final outputs of the pretrained level above.
* Both: x0- (or eps-) denoising loss, and a collision loss (hinge on the differentiable
  signed distance of the denoised states, robot radius and a margin included, against the true
  training geometry) on diffusion steps near the end of the reverse process only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from cdmp.cascade.model import CascadeConfig
from cdmp.data.hierarchy import densify, subsample_offsets
from cdmp.diffusion.samplers import DDIMScheduler
from cdmp.learned import symmetry
from cdmp.learned.data import TrainingData
from cdmp.types import path_lengths


@dataclass
class LossConfig:
    collision_weight: float = 0.5
    collision_margin: float = 0.01
    collision_t_frac: float = 0.3  # collision loss only where t < frac * n_train_steps
    # the hinge asks no more clearance than the expert's own plan has at the same point: an
    # expert that runs closer than the margin (near contact; or planned against another
    # model of the robot than the loss's spheres, as the Panda's MoveIt-model data are) is
    # not a plan to push off. The plain hinge charged the Panda's expert plans, and the
    # levels trained with it predict twice as far off the expert's plan wherever it acts
    # (t below collision_t_frac) as elsewhere (docs/panda.md).
    collision_relative: bool = True
    ref_noise: float = 0.12  # max std of the noise on reference points (normalised units)
    pool_fraction: float = 0.5  # share of lower-level batches whose reference is from the pool
    per_obs: int = 4  # samples (offsets / windows) per observation in a batch
    # "d4": each observation's problem turned by a random quarter turn and mirrored or not
    # (the image, its plans' states, start, goal and references alike; the collision loss
    # reads the plans turned back): eight maps for every one drawn (2D images only)
    augment: str = "none"
    # each observation's problem drawn with a probability in proportion to its expert plan's
    # detour (path length over the straight distance between its ends, capped at
    # DETOUR_CAP) to this power: winding routes drawn more often (0: every problem alike)
    detour_power: float = 0.0


DETOUR_CAP = 4.0  # detours longer than this many times the straight distance weigh as this


def detour_ratios(traj: np.ndarray) -> np.ndarray:
    """Each plan's path length over the straight distance between its ends, in
    ``[1, DETOUR_CAP]`` (a plan that ends where it starts: the cap): ``traj (N, H, D)`` ->
    ``(N,)``."""
    traj = np.asarray(traj, dtype=np.float64)
    length = path_lengths(traj)
    chord = np.linalg.norm(traj[:, -1] - traj[:, 0], axis=1)
    ratio = np.divide(length, chord, out=np.full_like(length, DETOUR_CAP), where=chord > 1e-9)
    return np.clip(ratio, 1.0, DETOUR_CAP)


def detour_weights(ratios: np.ndarray, power: float) -> np.ndarray | None:
    """The probability of drawing each plan, from their :func:`detour_ratios` ``(N,)``
    (:attr:`LossConfig.detour_power`): ``(N,)`` summing to 1, or None for ``power`` 0
    (uniform)."""
    if power < 0:
        raise ValueError(f"detour_power must be >= 0, got {power}")
    if power == 0 or len(ratios) == 0:
        return None
    w = ratios ** float(power)
    return w / w.sum()


def _data_detours(data: TrainingData, chunk: int = 1 << 16) -> np.ndarray:
    """:func:`detour_ratios` of ``data``'s plans in world units, ``chunk`` plans at a time (the
    dataset is not copied whole) -> ``(N,)``."""
    parts = [detour_ratios(data.denorm(data.traj[i : i + chunk]).numpy())
             for i in range(0, len(data), chunk)]  # fmt: skip
    return np.concatenate(parts) if parts else np.zeros(0)


def collision_hinge(
    x0_norm: torch.Tensor, data: TrainingData, rows: torch.Tensor, radius: float, margin: float,
    expert_norm: torch.Tensor | None = None,
) -> torch.Tensor:  # fmt: skip
    """Mean hinge ``max(0, radius + margin - sdf)`` over states and motion midpoints of
    ``x0_norm (B, H, D)`` (normalised) against rows' true obstacles -> ``(B,)``; with the
    expert's plan ``expert_norm (B, H, D)``, never asking more than its clearance at the
    same point (:meth:`TrainingData.hinge`). In fp32 under autocast too (distances to a few
    millimetres are lost in bf16)."""
    with torch.autocast(x0_norm.device.type, enabled=False):
        expert = None if expert_norm is None else data.denorm(expert_norm.float())
        return data.hinge(data.denorm(x0_norm.float()), rows, radius, margin, expert)


class _LevelObjective:
    def __init__(
        self, cfg: CascadeConfig, data: TrainingData, level: int, loss: LossConfig | None = None
    ):
        self.cfg, self.data, self.level = cfg, data, level
        self.loss_cfg = loss or LossConfig()
        # the rows' drawing weights (world units: the detour of the plan as planned)
        power = self.loss_cfg.detour_power
        self._row_p = detour_weights(_data_detours(data), power) if power else None
        self.sched = DDIMScheduler(cfg.n_train_steps, cfg.schedule, cfg.prediction, clip=None)
        self.radius = float(cfg.robot_params.get("radius", 0.0))
        if self.loss_cfg.augment not in symmetry.SYMMETRIES:
            raise ValueError(
                f"augment {self.loss_cfg.augment!r}: one of {', '.join(symmetry.SYMMETRIES)}"
            )
        if self.loss_cfg.augment == "d4":
            symmetry.check_frame(cfg.lower, cfg.upper, cfg.obs)

    def to(self, device) -> None:
        """The loss's tensors (the rows' true geometry) onto the model's device."""
        self.data.loss_to(device)

    def _rows(self, rng, batch_size):
        per = self.loss_cfg.per_obs
        p = max(1, batch_size // per)
        if self._row_p is None:
            rows = rng.integers(0, len(self.data), p)
        else:
            rows = rng.choice(len(self.data), p, p=self._row_p)
        return rows, np.repeat(rows, per)

    def _augmented(self, batch: dict, rng: np.random.Generator) -> dict:
        """The batch with each observation's problem under a random symmetry of the frame
        (``augment`` "d4"; "none": as it is). Adds ``g (B,)``, each row's element, which
        :meth:`loss` undoes for the collision loss against the row's true geometry."""
        if self.loss_cfg.augment == "none":
            return batch
        n_obs = batch["obs"].shape[0]
        g_obs = torch.from_numpy(rng.integers(0, len(symmetry.D4), n_obs))
        g = g_obs.repeat_interleave(self.loss_cfg.per_obs)
        out = dict(batch, g=g, obs=symmetry.apply_images(batch["obs"], g_obs))
        out["x0"] = symmetry.apply_states(batch["x0"], g)
        b = len(g)
        out["q"] = symmetry.apply_states(batch["q"].reshape(b, 2, 2), g).reshape(b, 4)
        if batch.get("ref") is not None:
            out["ref"] = symmetry.apply_states(batch["ref"], g)
        return out

    def loss(self, model, batch, generator):
        x0, q, ref = batch["x0"], batch["q"], batch.get("ref")
        b = x0.shape[0]
        # drawn by the (CPU) generator on any device: the same stream on a GPU as here
        t = torch.randint(0, self.cfg.n_train_steps, (b,), generator=generator).to(x0.device)
        noise = torch.randn(x0.shape, generator=generator).to(x0.device)
        x_t = self.sched.add_noise(x0, noise, t)
        x_t[:, 0], x_t[:, -1] = x0[:, 0], x0[:, -1]  # inpainted states are given, not noised
        feat = model.encode_obs(batch["obs"]).repeat_interleave(self.loss_cfg.per_obs, 0)
        out = model(x_t, t, feat, q, ref)
        if self.cfg.prediction == "sample":
            diff = F.mse_loss(out, x0)
            x0_hat = out
        else:
            diff = F.mse_loss(out, noise)
            x0_hat = self.sched.predict_x0(out, x_t, t)
        # the collision loss on late steps only (computed only there: on the Panda it is the
        # sphere model against every primitive of the row)
        late = torch.nonzero(t < self.loss_cfg.collision_t_frac * self.cfg.n_train_steps)[:, 0]
        if len(late):
            pred, expert = x0_hat[late], x0[late]
            if "g" in batch:  # the plans in the rows' own frame, where their geometry is
                pred = symmetry.undo_states(pred, batch["g"][late])
                expert = symmetry.undo_states(expert, batch["g"][late])
            hinge = collision_hinge(
                pred,
                self.data,
                batch["rows"][late],
                self.radius,
                self.loss_cfg.collision_margin,
                expert if self.loss_cfg.collision_relative else None,
            )
            coll = hinge.mean()
        else:
            coll = x0_hat.sum() * 0.0
        loss = diff + self.loss_cfg.collision_weight * coll
        return loss, {"diffusion": diff.item(), "collision": coll.item()}


class TopObjective(_LevelObjective):
    """Level K: the plan every ``n_K`` states, from a random start offset."""

    def __init__(self, cfg, data, loss=None):
        super().__init__(cfg, data, cfg.levels, loss)

    def batch(self, rng, batch_size):
        obs_rows, rows = self._rows(rng, batch_size)
        n = self.cfg.steps[-1]
        offsets = rng.integers(0, n, len(rows))
        x0 = torch.from_numpy(subsample_offsets(self.data.traj[rows].numpy(), n, offsets))
        q = torch.cat([x0[:, 0], x0[:, -1]], dim=-1)
        batch = {
            "x0": x0,
            "q": q,
            "obs": self.data.obs(obs_rows, rng),
            "rows": torch.from_numpy(rows),
        }
        return self._augmented(batch, rng)


class LowerObjective(_LevelObjective):
    """Level k < K: windows of ``2r + 1`` states of the level-k plan; the reference is the
    level-(k+1) states at the window's start, middle and end, densified, perturbed by noise or
    taken from a pool of outputs of the pretrained level above."""

    def __init__(self, cfg, data, level: int, loss=None, pool: dict | None = None):
        super().__init__(cfg, data, level, loss)
        self.pool = pool  # {"rows": (M,), "coarse": (M, H_K, D)} from the top level

    def batch(self, rng, batch_size):
        obs_rows, rows = self._rows(rng, batch_size)
        nk = self.cfg.steps[self.level - 1]
        r = self.cfg.steps[self.level] // nk
        traj_k = self.data.traj[rows][:, ::nk]  # level-k version of the plan
        length = traj_k.shape[1]
        if self.cfg.lower_mode == "subgoals":  # Hierarchical Diffuser: r + 1 states, no ref
            s = r * rng.integers(0, (length - 1) // r, len(rows))
            idx = torch.from_numpy(s[:, None] + np.arange(r + 1)[None])
            x0 = torch.gather(traj_k, 1, idx[:, :, None].expand(-1, -1, traj_k.shape[-1]))
            batch = {
                "x0": x0,
                "q": torch.cat([x0[:, 0], x0[:, -1]], dim=-1),
                "ref": None,
                "obs": self.data.obs(obs_rows, rng),
                "rows": torch.from_numpy(rows),
            }
            return self._augmented(batch, rng)
        s = rng.integers(0, length - 2 * r, len(rows))
        mids = {}
        if self.pool is not None and self.level == self.cfg.levels - 1:
            mids = self._pool_mids(rng, rows, s, r)  # may align s with the top level's grid
        idx = torch.from_numpy(s[:, None] + np.arange(2 * r + 1)[None])
        x0 = torch.gather(traj_k, 1, idx[:, :, None].expand(-1, -1, traj_k.shape[-1]))
        c = x0[:, [0, r, 2 * r]].clone()
        sigma = torch.from_numpy(rng.uniform(0, self.loss_cfg.ref_noise, (len(rows), 1, 1)))
        sigma = sigma.float()
        noise = torch.from_numpy(rng.standard_normal(c.shape)).float() * sigma
        c[:, 1] = c[:, 1] + noise[:, 1]
        for i, mid in mids.items():
            if torch.linalg.norm(mid - x0[i, r]) < 0.3:  # same route as the expert's
                c[i, 1] = mid
        ref = densify(c, r)
        ref = ref + 0.25 * sigma * torch.from_numpy(rng.standard_normal(ref.shape)).float()
        ref[:, 0], ref[:, -1] = x0[:, 0], x0[:, -1]
        q = torch.cat([x0[:, 0], x0[:, -1]], dim=-1)
        batch = {
            "x0": x0,
            "q": q,
            "ref": ref,
            "obs": self.data.obs(obs_rows, rng),
            "rows": torch.from_numpy(rows),
        }
        return self._augmented(batch, rng)

    def _pool_mids(self, rng, rows, s, r) -> dict[int, torch.Tensor]:
        """For a share of the rows, the middle reference state from the pretrained top level's
        outputs (noisy intermediates and finals), the window aligned with its grid."""
        by_row, coarse = self.pool["by_row"], self.pool["coarse"]
        out = {}
        use = rng.random(len(rows)) < self.loss_cfg.pool_fraction
        for i in np.nonzero(use)[0]:
            cand = by_row.get(int(rows[i]))
            if not cand:
                continue
            j = cand[int(rng.integers(len(cand)))]
            w = int(rng.integers((coarse.shape[1] - 1) // 2))
            s[i] = 2 * r * w
            out[int(i)] = coarse[j, 2 * w + 1]
        return out
