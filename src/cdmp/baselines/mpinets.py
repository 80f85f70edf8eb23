"""MπNets (Fishman et al., *Motion Policy Networks*, CoRL 2022) as its paper and public code
have it: an observation encoder (PointNet++ over a labelled cloud of the robot, the obstacles
and the target; on 2D a CNN over the occupancy, the disk and the goal) and a configuration
encoder feed an MLP that predicts the next normalised step Δq; rolled out from the start,
the robot re-observed where it is at every step, until the goal is within tolerance or a
step limit. Trained on expert states with the point-match and collision losses, the input
configuration perturbed (:class:`MPiNetsConfig` says what and why). Configurations
``(B, D)`` are normalised to [-1, 1] by the robot's limits."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from cdmp.data.normalize import Normalizer
from cdmp.geometry.sampling3d import scene_points_rows
from cdmp.learned.data import TrainingData
from cdmp.learned.frame import frame_for, into_frame
from cdmp.learned.observe import OBSTACLE, ROBOT, TARGET, observe, obstacle_points
from cdmp.models.encoders import (
    POINTNET_DEFAULT,
    ConfigEncoder,
    ImageEncoder,
    PointNet2Encoder,
)
from cdmp.models.layers import mlp
from cdmp.planning import Deadline, PlannerOptions, checkpoint_path
from cdmp.types import PlanRecord, PlanResult

MPINETS_FORMAT = "cdmp.mpinets/v2"  # v1: the robot's points stayed where it started


@dataclass
class MPiNetsConfig:
    """MπNets (Fishman et al., 2022) as its public code has it, on cdmp's problems, whose
    goal is a configuration (MπNets': a hand pose): the observation shows the robot where it
    *is* at every step (a point cloud: its surface points at ``q_t``, label 0; the obstacle
    points, 1; the target's points, here the robot's at the goal, 2; a 2D image: the
    occupancy, the disk at ``q_t`` and the disk at the goal as three channels), and the goal
    configuration joins ``q_t`` in the configuration encoder. Trained on every expert state
    (the last one's target is itself: the policy learns to stop), ``q_t`` perturbed by
    ``input_noise`` (world units: MπNets' 0.015 rad on the Panda), target the expert's next
    state; loss: the point-match loss (MSE + L1 of the robot's surface points where the
    prediction and where the expert's next state puts them) plus ``collision_weight`` × the
    hinge ``max(0, margin - sdf)`` of those points against the true obstacles."""

    state_dim: int = 2
    obs: str = "image"  # or "points" (panda: labelled cloud, PointNet++ as MπNets)
    image_size: int = 64
    n_scene_points: int = 4096
    n_robot_points: int = 2048
    n_target_points: int = 128  # MπNets' target points
    n_loss_points: int = 1024  # MπNets' fixed points of the losses (the links that move)
    pointnet: tuple = POINTNET_DEFAULT  # PointNet++ centres (two layers), neighbours
    obs_dim: int = 256
    cfg_dim: int = 128
    hidden: int = 512
    lower: tuple = (-1.0, -1.0)
    upper: tuple = (1.0, 1.0)
    radius: float = 0.03
    # std of the noise on q_t in training, world units (rad, m): MπNets' 0.015 rad on the
    # Panda; on the 2D disk a fifth of an expert step (0.025)
    input_noise: float = 0.005
    point_match_weight: float = 1.0  # MπNets' weights
    collision_weight: float = 5.0
    # the hinge's margin, world units: MπNets' 3 cm on the Panda; on the 2D disk a third of
    # its radius (the experts' plans pass closer than 3 cm to the 2D obstacles)
    collision_margin: float = 0.01
    max_steps: int = 150  # MπNets' rollout limit
    per_obs: int = 1  # training samples per scene in a batch
    robot_model: str | None = None  # the robot's collision model (None: disk2d / legacy)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["lower"], d["upper"] = list(self.lower), list(self.upper)
        d["pointnet"] = list(self.pointnet)
        return d


# MπNets' own values on the Panda, where the dataclass's defaults are the 2D disk's
CLOUD_DEFAULTS = {"input_noise": 0.015, "collision_margin": 0.03}


class MPiNetsPolicy(nn.Module):
    """``(obs_feat (B, obs_dim), q (B, D), goal (B, D)) -> Δq (B, D)`` (normalised)."""

    def __init__(self, cfg: MPiNetsConfig):
        super().__init__()
        self.cfg = cfg
        if cfg.obs == "image":
            self.obs_encoder: nn.Module = ImageEncoder(cfg.image_size, cfg.obs_dim, channels=3)
        else:
            c1, c2, k = cfg.pointnet
            self.obs_encoder = PointNet2Encoder(3, 1, cfg.obs_dim, centers=(c1, c2), k=k)
        self.cfg_encoder = ConfigEncoder(2 * cfg.state_dim, cfg.cfg_dim)
        self.head = mlp([cfg.obs_dim + cfg.cfg_dim, cfg.hidden, cfg.hidden, cfg.state_dim])

    def encode_obs(self, obs: torch.Tensor) -> torch.Tensor:
        """Images ``(B, 3, S, S)`` or labelled clouds ``(B, N, 4)`` -> ``(B, obs_dim)``."""
        return self.obs_encoder(obs)

    def forward(self, feat: torch.Tensor, q: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([feat, self.cfg_encoder(torch.cat([q, goal], -1))], -1))


def disk_images(x: torch.Tensor, radius: float, lower, upper, size: int) -> torch.Tensor:
    """The disk at centres ``x (B, 2)`` (world units) drawn as ``render_occupancy`` draws
    obstacles (anti-aliased, row 0 at the top) -> ``(B, size, size)`` in [0, 1]."""
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    px = (hi - lo) / size
    xs = torch.tensor(lo[0] + (np.arange(size) + 0.5) * px[0], dtype=x.dtype)
    ys = torch.tensor(hi[1] - (np.arange(size) + 0.5) * px[1], dtype=x.dtype)
    d = torch.sqrt(
        (xs[None, None, :] - x[:, None, None, 0]) ** 2
        + (ys[None, :, None] - x[:, None, None, 1]) ** 2
    )
    return (0.5 - (d - radius) / float(px.mean())).clamp(0.0, 1.0)


def policy_images(occ: torch.Tensor, q: torch.Tensor, goal: torch.Tensor, cfg) -> torch.Tensor:
    """MπNets' observation on 2D: occupancy ``(B, S, S)``, the disk at ``q (B, 2)`` and at
    ``goal (B, 2)`` (world units) -> ``(B, 3, S, S)``."""
    s = occ.shape[-1]
    here = disk_images(q, cfg.radius, cfg.lower, cfg.upper, s)
    there = disk_images(goal, cfg.radius, cfg.lower, cfg.upper, s)
    return torch.stack([occ, here, there], dim=1)


def policy_clouds(
    scene: np.ndarray, q: np.ndarray, goal: np.ndarray, cfg, rng: np.random.Generator
) -> torch.Tensor:
    """MπNets' labelled cloud: obstacle points ``scene (B, M, 3)``, the robot's surface
    points at ``q (B, 7)`` and the target's (the robot's at ``goal (B, 7)``), radians ->
    ``(B, n_robot + M + n_target, 4)`` float32 (robot, obstacle, target rows)."""
    from cdmp.robots.panda.surface import robot_points_rows

    rob = robot_points_rows(np.asarray(q, np.float64), cfg.n_robot_points, rng)
    tgt = robot_points_rows(np.asarray(goal, np.float64), cfg.n_target_points, rng)
    b = len(rob)

    def label(p, v):
        return np.concatenate([p, np.full((b, p.shape[1], 1), v)], 2)

    cloud = np.concatenate([label(rob, ROBOT), label(scene, OBSTACLE), label(tgt, TARGET)], 1)
    return torch.tensor(cloud, dtype=torch.float32)


class MPiNetsObjective:
    """One batch: expert states ``q_t`` of random plans at any step (the last included),
    perturbed, each with its own observation of the robot at ``q_t``; the loss of
    :class:`MPiNetsConfig`."""

    def __init__(self, cfg: MPiNetsConfig, data: TrainingData):
        self.cfg, self.data = cfg, data
        span = np.asarray(cfg.upper, float) - np.asarray(cfg.lower, float)
        self.noise = torch.tensor(2 * cfg.input_noise / span, dtype=torch.float32)  # normalised
        if cfg.obs == "points":
            from cdmp.robots.panda.surface import SurfacePoints

            self.points = SurfacePoints(cfg.n_loss_points)

    def to(self, device) -> None:
        """The loss's tensors (true geometry, the loss points' kinematics) onto ``device``."""
        self.data.loss_to(device)
        if self.cfg.obs == "points":
            self.points = self.points.to(device)

    def batch(self, rng, batch_size):
        per = self.cfg.per_obs
        obs_rows = rng.integers(0, len(self.data), max(1, batch_size // per))
        rows = np.repeat(obs_rows, per)
        last = self.data.traj.shape[1] - 1
        t = rng.integers(0, last + 1, len(rows))  # every state: the last one's target is itself
        tr = self.data.traj[rows]
        ar = np.arange(len(rows))
        q, nxt, goal = tr[ar, t], tr[ar, np.minimum(t + 1, last)], tr[:, -1]
        eps = torch.from_numpy(rng.standard_normal(q.shape).astype(np.float32))
        q = (q + self.noise * eps).clamp(-1, 1)  # within the limits, as MπNets clamps
        x, g = self.data.denorm(q), self.data.denorm(goal)
        if self.cfg.obs == "image":
            obs = policy_images(self.data.image(rows), x, g, self.cfg)
        else:
            arrays = {k: v[rows] for k, v in self.data.arrays.items()}
            scene = scene_points_rows(arrays, self.cfg.n_scene_points, rng)
            obs = policy_clouds(scene, x.double().numpy(), g.double().numpy(), self.cfg, rng)
        return {"obs": obs, "q": q, "next": nxt, "goal": goal, "rows": torch.from_numpy(rows)}

    def loss(self, model, batch, generator):
        q = batch["q"]
        delta = model(model.encode_obs(batch["obs"]), q, batch["goal"])
        with torch.autocast(q.device.type, enabled=False):  # geometry in fp32 under autocast
            x = self.data.denorm((q + delta.float()).clamp(-1, 1))
            want = self.data.denorm(batch["next"])
            cfg = self.cfg
            if cfg.obs == "points":
                from cdmp.geometry.shapes3d import sdf_torch_rows

                pred = self.points(x).float()
                with torch.no_grad():
                    target = self.points(want).float()
                packed = {k: v[batch["rows"]] for k, v in self.data.packed.items()}
                sd = sdf_torch_rows(pred, packed)
                coll = F.relu(cfg.collision_margin - sd).mean()
            else:  # the disk's surface points move with its centre
                pred, target = x, want
                coll = self.data.hinge(x[:, None], batch["rows"], cfg.radius, cfg.collision_margin)
                coll = coll.mean()
        match = F.mse_loss(pred, target) + F.l1_loss(pred, target)
        total = cfg.point_match_weight * match + cfg.collision_weight * coll
        return total, {"point_match": match.item(), "collision": coll.item()}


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
    meta = json.loads(f.read_text())
    if meta.get("format") != MPINETS_FORMAT:
        raise InputError(
            f,
            f"an mpinets checkpoint of format {meta.get('format')!r}, not {MPINETS_FORMAT} "
            "(before v2 the policy saw the robot only where it started); retrain it with "
            "`cdmp train --method mpinets`",
            field="format",
        )
    cfg = MPiNetsConfig(**meta["config"])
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
        goal = np.asarray(problem.goal, np.float64)
        if cfg.obs == "image":
            occ = torch.as_tensor(obs)[None]
            gw = torch.as_tensor(goal, dtype=torch.float32)[None]
        else:  # the obstacle points stay; the robot's are drawn anew at every step
            scene = obstacle_points(obs)[None]

        def view(x: np.ndarray) -> torch.Tensor:
            """The observation with the robot at ``x (D,)`` (world units)."""
            if cfg.obs == "image":
                return policy_images(occ, torch.as_tensor(x, dtype=torch.float32)[None], gw, cfg)
            return policy_clouds(scene, x[None], goal[None], cfg, rng)

        q = nz.norm(torch.as_tensor(problem.start, dtype=torch.float32))[None]
        g = nz.norm(torch.as_tensor(goal, dtype=torch.float32))[None]
        states = [np.asarray(problem.start, float)]
        with rec.stage("rollout"):
            for _ in range(cfg.max_steps):
                if deadline.passed():
                    rec.out_of_time = "rollout"
                    break
                q = (q + m(m.encode_obs(view(states[-1])), q, g)).clamp(-1, 1)
                x = nz.denorm(q[0]).numpy().astype(np.float64)
                states.append(x)
                if robot.goal_error(x[None], goal)[0] <= robot.goal_tolerance:
                    break
        rec.steps = len(states) - 1
        traj = np.stack(states)
        if frame is not None:
            traj = frame.back(traj)
            traj[0] = original.start  # the end stays where the rollout reached
        return PlanResult(traj, record=rec)


def mpinets_config_for(
    dataset,
    points: tuple[int, int] = (4096, 2048),
    pointnet: tuple[int, int, int] = POINTNET_DEFAULT,
    loss_points: int = 1024,
) -> MPiNetsConfig:
    """The policy's config for ``dataset``'s robot (what ``cdmp train --method mpinets``
    trains): an image for the disk, a labelled cloud of ``points`` (obstacle, robot) else."""
    robot = dataset.domain.robot()
    obs = "image" if robot.name == "disk2d" else "points"
    return MPiNetsConfig(
        state_dim=robot.dof,
        obs=obs,
        n_scene_points=points[0],
        n_robot_points=points[1],
        pointnet=tuple(pointnet),
        n_loss_points=loss_points,
        lower=tuple(robot.lower),
        upper=tuple(robot.upper),
        radius=float(getattr(robot, "radius", 0.0)),
        robot_model=getattr(robot, "model_id", None),
        **({} if obs == "image" else CLOUD_DEFAULTS),
    )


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
    loss_points: int = 1024,
    precision: str = "auto",
    workers: int | None = None,
) -> MPiNetsPolicy:
    """``init``: an mpinets checkpoint (``policy/model.safetensors``) to start from;
    ``loss_points``: the Panda's fixed surface points of the losses (MπNets: 1024);
    ``precision``, ``workers``: as :class:`cdmp.training.loop.TrainConfig` has them."""
    from cdmp.data.dataset import ExpertDataset
    from cdmp.training.loop import TrainConfig, load_init, pick_device, train

    ds = ExpertDataset(data_dir)
    ds.check_robot_model()
    t = ds.column("trajectory").shape[1] - 1
    cfg = mpinets_config_for(ds, points, pointnet, loss_points)
    rows = None if limit is None else np.arange(min(limit, len(ds)))
    data = TrainingData(ds, cfg, rows=rows, states=t + 1)
    model = MPiNetsPolicy(cfg)
    tc = TrainConfig(
        steps=steps,
        batch_size=batch_size,
        lr=lr,
        seed=seed,
        snapshot_every=snapshot_every,
        precision=precision,
        workers=workers,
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
