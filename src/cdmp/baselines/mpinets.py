"""An MπNets-style policy: observation encoder + configuration encoder + MLP that predicts the
next normalised step Δq, rolled out until the goal is within tolerance or a step limit.
Trained on expert transitions with an L2 loss plus a collision loss, and input noise on the
current configuration, as MπNets does. All shapes ``(B, D)``, normalised to [-1, 1]."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from cdmp.data.normalize import Normalizer
from cdmp.learned.data import TrainingData
from cdmp.learned.frame import frame_for, into_frame
from cdmp.learned.observe import observe
from cdmp.models.encoders import (
    POINTNET_DEFAULT,
    ConfigEncoder,
    ImageEncoder,
    PointNet2Encoder,
)
from cdmp.models.layers import mlp
from cdmp.planning import Deadline, PlannerOptions, checkpoint_path
from cdmp.types import PlanRecord, PlanResult

MPINETS_FORMAT = "cdmp.mpinets/v1"


@dataclass
class MPiNetsConfig:
    state_dim: int = 2
    obs: str = "image"  # or "points" (panda: labelled cloud, PointNet++ as MπNets)
    image_size: int = 64
    n_scene_points: int = 4096
    n_robot_points: int = 2048
    pointnet: tuple = POINTNET_DEFAULT  # PointNet++ centres (two layers), neighbours
    obs_dim: int = 256
    cfg_dim: int = 128
    hidden: int = 512
    lower: tuple = (-1.0, -1.0)
    upper: tuple = (1.0, 1.0)
    radius: float = 0.03
    # std of the noise on q_t in training (normalised units): a fifth of a 2D expert step
    # (0.025); at 0.02 the targets were mostly undoing the noise and rollouts crawled
    input_noise: float = 0.005
    collision_weight: float = 0.5
    collision_margin: float = 0.01
    max_steps: int = 150
    per_obs: int = 4
    robot_model: str | None = None  # the robot's collision model (None: disk2d / legacy)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["lower"], d["upper"] = list(self.lower), list(self.upper)
        d["pointnet"] = list(self.pointnet)
        return d


class MPiNetsPolicy(nn.Module):
    """``(obs_feat (B, obs_dim), q (B, D), goal (B, D)) -> Δq (B, D)`` (normalised)."""

    def __init__(self, cfg: MPiNetsConfig):
        super().__init__()
        self.cfg = cfg
        if cfg.obs == "image":
            self.obs_encoder: nn.Module = ImageEncoder(cfg.image_size, cfg.obs_dim)
        else:
            c1, c2, k = cfg.pointnet
            self.obs_encoder = PointNet2Encoder(3, 1, cfg.obs_dim, centers=(c1, c2), k=k)
        self.cfg_encoder = ConfigEncoder(2 * cfg.state_dim, cfg.cfg_dim)
        self.head = mlp([cfg.obs_dim + cfg.cfg_dim, cfg.hidden, cfg.hidden, cfg.state_dim])

    def encode_obs(self, obs: torch.Tensor) -> torch.Tensor:
        """Images ``(B, S, S)`` or labelled clouds ``(B, N, 4)`` -> ``(B, obs_dim)``."""
        return self.obs_encoder(obs)

    def forward(self, feat: torch.Tensor, q: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([feat, self.cfg_encoder(torch.cat([q, goal], -1))], -1))


class MPiNetsObjective:
    def __init__(self, cfg: MPiNetsConfig, data: TrainingData):
        self.cfg, self.data = cfg, data

    def batch(self, rng, batch_size):
        per = self.cfg.per_obs
        obs_rows = rng.integers(0, len(self.data), max(1, batch_size // per))
        rows = np.repeat(obs_rows, per)
        t = rng.integers(0, self.data.traj.shape[1] - 1, len(rows))
        tr = self.data.traj[rows]
        ar = np.arange(len(rows))
        q, nxt = tr[ar, t], tr[ar, t + 1]
        return {
            "obs": self.data.obs(obs_rows, rng),
            "q": q,
            "next": nxt,
            "goal": tr[:, -1],
            "rows": torch.from_numpy(rows),
        }

    def loss(self, model, batch, generator):
        noise = self.cfg.input_noise * torch.randn(batch["q"].shape, generator=generator)
        q = batch["q"] + noise
        feat = model.encode_obs(batch["obs"]).repeat_interleave(self.cfg.per_obs, 0)
        delta = model(feat, q, batch["goal"])
        # target: from the noisy input back onto the expert's next state (MπNets' recovery)
        target = batch["next"] - q
        nxt = q + delta
        x = self.data.denorm(nxt)
        if self.cfg.obs == "points":
            # MπNets' point-match loss: the arm's points (here its sphere centres) where the
            # prediction puts them against where the expert's next state does, relative to
            # how far that step moves them (in raw m^2, ~1e-4, the collision term drowned it
            # and the policy learned no motion)
            x_next = self.data.denorm(batch["next"])
            pred = self.data.spheres.centres(x.double()).float()
            with torch.no_grad():
                want = self.data.spheres.centres(x_next.double()).float()
                here = self.data.spheres.centres(self.data.denorm(q).double()).float()
                scale = ((want - here) ** 2).mean().clamp(min=1e-10)
            l2 = F.mse_loss(pred, want) / scale
        else:
            l2 = F.mse_loss(delta, target)
        coll = self.data.hinge(
            x[:, None], batch["rows"], self.cfg.radius, self.cfg.collision_margin
        ).mean()
        return l2 + self.cfg.collision_weight * coll, {"l2": l2.item(), "collision": coll.item()}


def save_mpinets(path, model: MPiNetsPolicy) -> None:
    from cdmp.io import atomic_write_text
    from cdmp.training.loop import save_model

    path = Path(path)
    save_model(path / "policy", model, model.cfg.to_dict())
    atomic_write_text(
        path / "mpinets.json", json.dumps({"format": MPINETS_FORMAT, "config": model.cfg.to_dict()})
    )


def load_mpinets(path, device="cpu") -> MPiNetsPolicy:
    from cdmp.io import InputError
    from cdmp.training.loop import load_state

    f = Path(path) / "mpinets.json"
    if not f.exists():
        raise InputError(
            f, "not an mpinets checkpoint (train one with `cdmp train --method mpinets`)"
        )
    cfg = MPiNetsConfig(**json.loads(f.read_text())["config"])
    m = MPiNetsPolicy(cfg)
    m.load_state_dict(load_state(Path(path) / "policy"))
    return m.to(device).eval()


class MPiNetsPlanner:
    name = "mpinets"

    def __init__(self, options: PlannerOptions):
        self.options = options
        self._model = None

    def model(self, robot_name: str) -> MPiNetsPolicy:
        if self._model is None:
            path = checkpoint_path(self.options, robot_name, "mpinets", "mpinets")
            self._model = load_mpinets(path)
        return self._model

    def prepare(self, robot) -> None:
        """Load the checkpoint for ``robot`` and refuse one made with another robot model."""
        from cdmp.robots import check_model

        m = self.model(robot.name)
        src = checkpoint_path(self.options, robot.name, "mpinets", "mpinets")
        check_model(m.cfg.robot_model, robot, src, "checkpoint")
        self._frame(m, robot)  # a workspace it cannot map is refused here

    @staticmethod
    def _frame(m, robot):
        """The map of a 2D problem's units into the policy's training frame (None: same)."""
        return frame_for(robot, m.cfg.lower, m.cfg.upper, m.cfg.radius)

    @torch.no_grad()
    def plan(self, problem, robot, rng):
        rec = PlanRecord()
        if self._model is None:
            with rec.stage("load"):  # the checkpoint, on the first plan only
                self.model(robot.name)
        m = self.model(robot.name)
        deadline = Deadline(self.options.time_limit)  # the budget starts after any load
        frame = self._frame(m, robot)
        if frame is not None:  # rolled out in the training frame, the plan mapped back
            original = problem
            problem, robot = into_frame(problem, robot, frame, m.cfg.lower, m.cfg.upper)
        cfg = m.cfg
        nz = Normalizer(cfg.lower, cfg.upper)
        with rec.stage("observe"):
            obs = observe(problem, robot, cfg, rng)
        with rec.stage("encode"):
            feat = m.encode_obs(torch.as_tensor(obs)[None])
        q = nz.norm(torch.as_tensor(problem.start, dtype=torch.float32))[None]
        g = nz.norm(torch.as_tensor(problem.goal, dtype=torch.float32))[None]
        states = [np.asarray(problem.start, float)]
        with rec.stage("rollout"):
            for _ in range(cfg.max_steps):
                if deadline.passed():
                    rec.out_of_time = "rollout"
                    break
                q = (q + m(feat, q, g)).clamp(-1, 1)
                x = nz.denorm(q[0]).numpy().astype(np.float64)
                states.append(x)
                if robot.goal_error(x[None], problem.goal)[0] <= robot.goal_tolerance:
                    break
        rec.steps = len(states) - 1
        traj = np.stack(states)
        if frame is not None:
            traj = frame.back(traj)
            traj[0] = original.start  # the end stays where the rollout reached
        return PlanResult(traj, record=rec)


def train_mpinets(
    data_dir,
    out,
    steps: int,
    batch_size: int,
    lr: float,
    seed: int,
    limit: int | None = None,
    device=None,
    snapshot_every: int = 0,
    progress: bool = True,
    points: tuple[int, int] = (4096, 2048),
    pointnet: tuple[int, int, int] = POINTNET_DEFAULT,
    init: str | None = None,
) -> MPiNetsPolicy:
    """``init``: an mpinets checkpoint (``policy/model.safetensors``) to start from."""
    from cdmp.data.dataset import ExpertDataset
    from cdmp.training.loop import TrainConfig, load_init, pick_device, train

    ds = ExpertDataset(data_dir)
    ds.check_robot_model()
    robot = ds.domain.robot()
    t = ds.column("trajectory").shape[1] - 1
    obs = "image" if robot.name == "disk2d" else "points"
    cfg = MPiNetsConfig(
        state_dim=robot.dof,
        obs=obs,
        n_scene_points=points[0],
        n_robot_points=points[1],
        pointnet=tuple(pointnet),
        lower=tuple(robot.lower),
        upper=tuple(robot.upper),
        radius=float(getattr(robot, "radius", 0.0)),
        robot_model=getattr(robot, "model_id", None),
    )
    rows = None if limit is None else np.arange(min(limit, len(ds)))
    data = TrainingData(ds, cfg, rows=rows, states=t + 1)
    model = MPiNetsPolicy(cfg)
    tc = TrainConfig(
        steps=steps, batch_size=batch_size, lr=lr, seed=seed, snapshot_every=snapshot_every
    )
    ema = train(
        model,
        MPiNetsObjective(cfg, data),
        tc,
        Path(out) / "train",
        cfg.to_dict(),
        pick_device(device),
        progress=progress,
        init=None if init is None else load_init(Path(init) / "policy", model),
    )
    from cdmp.training.loop import _dist

    if _dist()[0] == 0:  # under DDP only rank 0 writes
        save_mpinets(out, ema)
    return ema
