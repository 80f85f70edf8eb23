"""The cascade: K diffusion levels, coarse to fine, plus plan repair with the lowest level.

Level K (top) plans ``H_K = T / n_K + 1`` states from (observation, start, goal). Each lower
level k plans windows of ``2 r + 1`` states (``r = n_{k+1} / n_k``) running from one state of
the level above to the one two steps ahead: the window's ends are sub-goals (inpainted), and
the three states of the level above, linearly densified, are extra input channels (the
reference trajectory). All windows of all candidates run as one batch, so a level costs one
sampler call. Trajectories are ``(B, H, D)``, normalised to [-1, 1] by the robot's limits.
"""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import torch

from cdmp.data.hierarchy import coarse_windows, densify, stitch
from cdmp.data.normalize import Normalizer
from cdmp.diffusion.samplers import SAMPLERS
from cdmp.models.denoiser import Denoiser, DenoiserConfig
from cdmp.models.encoders import POINTNET_DEFAULT

CASCADE_FORMAT = "cdmp.cascade/v1"


@contextlib.contextmanager
def _no_stage(name: str):
    yield


@dataclass
class CascadeConfig:
    """What a cascade is: its levels, horizons, observation and networks (how it samples is
    :class:`SamplingConfig`, saved beside it).

    ``steps``: ``n_k`` for levels ``1..K`` (``n_1 = 1``: the dense plan); ``T`` = motions of
    the expert plan (``T + 1`` states), divisible by every ``n_k``, with ``T / n_k`` even.
    """

    steps: tuple[int, ...] = (1, 8)
    T: int = 64
    state_dim: int = 2
    lower: list[float] = field(default_factory=lambda: [-1.0, -1.0])
    upper: list[float] = field(default_factory=lambda: [1.0, 1.0])
    obs: str = "image"  # "image" (disk2d) or "points" (panda: labelled cloud, PointNet++)
    image_size: int = 64
    n_scene_points: int = 4096
    n_robot_points: int = 2048
    pointnet: tuple[int, int, int] = POINTNET_DEFAULT  # PointNet++ centres (two layers), k
    robot: str = "disk2d"
    robot_params: dict = field(default_factory=lambda: {"radius": 0.03})
    n_train_steps: int = 100
    schedule: str = "cosine"
    prediction: str = "sample"
    dims: tuple[int, ...] = (32, 64, 128)
    obs_dim: int = 256
    # "reference": the paper's cascade (windows of 2r + 1 states with reference channels);
    # "subgoals": Hierarchical Diffuser (windows of r + 1 states between consecutive
    # sub-goals, conditioned on the two sub-goals only)
    lower_mode: str = "reference"
    # channels of the image's local features read at each state (DenoiserConfig.local;
    # ``cdmp train --local-features``); 0: the whole map's vector alone (the paper's)
    local_feat: int = 0

    def __post_init__(self):
        if self.lower_mode not in ("reference", "subgoals"):
            raise ValueError(
                f"lower_mode must be 'reference' or 'subgoals', got {self.lower_mode!r}"
            )
        self.steps = tuple(int(s) for s in self.steps)
        self.dims = tuple(self.dims)
        self.pointnet = tuple(int(v) for v in self.pointnet)
        if self.steps[0] != 1 or any(b % a for a, b in zip(self.steps, self.steps[1:])):
            raise ValueError(f"steps must start at 1 and each divide the next, got {self.steps}")
        for n in self.steps:
            if self.T % n or (n > 1 and (self.T // n) % 2):
                raise ValueError(f"T = {self.T} must be divisible by {n} with T / n even")

    @property
    def levels(self) -> int:
        return len(self.steps)

    def horizon(self, k: int) -> int:
        """States planned by level ``k`` (1-based) in one call."""
        if k == self.levels:
            return self.T // self.steps[-1] + 1
        r = self.steps[k] // self.steps[k - 1]
        return r + 1 if self.lower_mode == "subgoals" else 2 * r + 1

    def denoiser_config(self, k: int) -> DenoiserConfig:
        no_ref = k == self.levels or self.lower_mode == "subgoals"
        return DenoiserConfig(
            state_dim=self.state_dim,
            horizon=self.horizon(k),
            ref_dim=0 if no_ref else self.state_dim,
            n_configs=2,
            obs=self.obs,
            image_size=self.image_size,
            point_dim=3,
            point_feat=1,
            pointnet=self.pointnet,
            obs_dim=self.obs_dim,
            dims=self.dims,
            local=self.local_feat,
        )

    def to_dict(self) -> dict:
        d = asdict(self)
        d["steps"], d["dims"] = list(self.steps), list(self.dims)
        d["pointnet"] = list(self.pointnet)
        return d


@dataclass(frozen=True)
class SamplingConfig:
    """How a trained cascade samples, screens and repairs a plan: saved with the checkpoint
    (``cascade.json: sampling``), overridden per run with ``dataclasses.replace`` (the command
    line's ``--candidates``, ``--repair-rounds`` ...). Every value means what it says: 0
    repair rounds repairs nothing."""

    sampler: str = "ddim"
    sample_steps: int = 5  # denoising steps per level
    # denoising steps of the levels below the top when other than sample_steps (0): they
    # start from the densified plan above, a smaller correction than repair's (which bends a
    # reference through an obstacle, and keeps sample_steps)
    lower_steps: int = 0
    candidates: int = 4  # dense plans per problem, in one batch (the best is kept)
    top_candidates: int = 64  # top-level plans screened (cheaply) before the best are refined
    # a first, cheaper draw from this many top-level plans (0: none): when one of its
    # candidates passes the check the plan is done; otherwise it is kept as the plan so far
    # and the draws go on as set (most problems are easy: they pay for the small batch only)
    quick_top_candidates: int = 0
    repair_rounds: int = 1
    repair_samples: int = 8  # lowest-level samples per repaired window
    # repair's bent references: half of them bent the way each invalid state gains clearance
    # from what the robot observes (the collision hinge's descent through the kinematics, on
    # the observation's distance field), the rest in the directions drawn as before
    repair_away: bool = False
    # after repair: rounds of re-planning the invalid runs with the whole cascade, between
    # the valid states around them (windows widening each round)
    replan_rounds: int = 0
    # top level guided away from what the robot observes (image only; 0: off): the step
    # weight, and the clearance beyond the radius it asks for, on half of the candidates
    observed_guidance: float = 0.0
    guidance_clearance: float = 0.03
    # fresh draws while the plan still fails the observation check (planners with repair)
    attempts: int = 1
    # 2D images on a square frame: each attempt after the first draws in another of the
    # frame's eight symmetries (the map turned or mirrored, start and goal with it, the plan
    # turned back: the network sees another input, so draws another route; False: every
    # attempt in the map as drawn)
    attempt_views: bool = False
    # clearance the observation check asks for; on the check's own grid of a point-cloud
    # scene (check_spacing > 0), the true clearance kept: each sphere asks for what the
    # grid's cover needs on top (GridCover.margins), and motions are certified
    check_margin: float = 0.01
    # 2D: pixels a side of the scene image the observation check renders for itself (0: it
    # checks on the network's input image)
    check_image: int = 0
    # point clouds: the spacing (m) of the even grid of surface points (edges and corners
    # included) the check looks at the scene with (closer than the network's input; 0: it
    # checks on the network's cloud, check_margin the whole margin); no collision gets
    # through, at any check_margin >= 0. A problem that brings its own cloud is checked on all
    # of its points, each sphere asking for check_margin plus the cloud's estimated gaps.
    check_spacing: float = 0.0
    # point clouds on the check's grid, a robot whose spheres cover its meshes (MoveIt's
    # Panda): what the spheres flag is settled by the mesh triangles they hold against each
    # grid point's supporting plane (CloudChecker's mesh layer: as safe, far less strict near
    # contact, 3-4x dearer there; off by default, on in the bundled Panda checkpoint, where
    # it lifts cascade-fallback: docs/panda.md)
    check_mesh: bool = False
    # with the mesh layer: the sphere set the fallback's tree search checks with instead
    # ("urdf": the spherized URDF's, tight, not conservative; "": the check's own), its path
    # certified by the full check
    search_spheres: str = ""
    # cascade-fallback: refine the candidates (when none passes) before falling back; off
    # where the fallback does more with that time (the Panda's: measured on validation)
    fallback_refine: bool = True
    # cascade-fallback: repair the drawn plan before falling back; off where the fallback
    # re-plans what is left invalid at once (the Panda's: repair fixed none of the 57 plans
    # it was tried on in the validation split, for 54 ms of each)
    fallback_repair: bool = True
    # cascade-fallback on a disk's image check: the looks at the scene its grid search may
    # take when the local re-plans fail (1: the check's own image; each one more: an image
    # twice as fine, the margin halved with the pixel; 0: no grid search, RRT-Connect only)
    fallback_looks: int = 3
    # cascade-fallback: the OMPL planner of its local and whole re-plans (a name of
    # cdmp.experts.ompl_planner.PLANNERS, or ``ompl:`` and an OMPL class name; "lbkpiece" in
    # the bundled Panda checkpoint, where it solved more of the plans RRT-Connect left at the
    # budget: docs/panda.md)
    fallback_planner: str = "rrt-connect"
    # cascade-opt (and a fallback that refines): Adam steps of refinement, and for a point
    # cloud whether its distance field is signed where the points close a surface (the
    # states inside an obstacle pushed out, not left where an unsigned distance points
    # nowhere useful; an image's field is signed always)
    refine_steps: int = 30
    # ... and where a candidate passes the check before refinement (cascade-opt refines it
    # for its path); refine_steps is then the most where none passes, and refinement stops
    # as soon as one does
    refine_valid_steps: int = 30
    refine_lr: float = 0.003  # Adam's step, a share of each joint's range (RefineConfig.lr)
    refine_signed: bool = True
    # refinement on a signed field (an image's; a cloud's with refine_signed): a state inside
    # an obstacle may step out past the tunnelling guard (RefineConfig.step_out); on in the
    # bundled Panda checkpoint (as measured there), off by default: on nav2d it solved 3 of
    # 500 fewer (docs/panda.md)
    refine_step_out: bool = False
    # refinement: the states first spread evenly along each candidate's polyline
    # (RefineConfig.respace), so that a long motion gets states the optimiser can move
    refine_respace: bool = False

    def __post_init__(self):
        if self.sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {sorted(SAMPLERS)}, got {self.sampler!r}")
        at_least = {
            "sample_steps": 1,
            "candidates": 1,
            "top_candidates": 0,
            "quick_top_candidates": 0,
            "lower_steps": 0,
            "check_image": 0,
            "repair_rounds": 0,
            "repair_samples": 1,
            "replan_rounds": 0,
            "attempts": 1,
            "fallback_looks": 0,
            "refine_steps": 0,
            "refine_valid_steps": 0,
        }
        for name, low in at_least.items():
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < low:
                raise ValueError(f"sampling {name} must be an integer >= {low}, got {v!r}")
        if self.search_spheres not in ("", "urdf", "fitted"):
            raise ValueError(f"sampling search_spheres must be '', 'urdf' or 'fitted', got "
                             f"{self.search_spheres!r}")  # fmt: skip
        from cdmp.experts.ompl_planner import PLANNERS, is_planner_name

        if not is_planner_name(self.fallback_planner):
            raise ValueError(f"sampling fallback_planner must be one of {sorted(PLANNERS)} or "
                             f"'ompl:' and an OMPL planner class, got "
                             f"{self.fallback_planner!r}")  # fmt: skip
        if not isinstance(self.check_mesh, bool):
            raise ValueError(f"sampling check_mesh must be true or false, got "
                             f"{self.check_mesh!r}")  # fmt: skip
        flags = ("fallback_refine", "fallback_repair", "refine_signed", "refine_step_out",
                 "refine_respace", "repair_away")  # fmt: skip
        for name in flags:
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"sampling {name} must be true or false, got "
                                 f"{getattr(self, name)!r}")  # fmt: skip
        if not self.refine_lr > 0:
            raise ValueError(f"sampling refine_lr must be > 0, got {self.refine_lr!r}")
        for name in ("observed_guidance", "guidance_clearance", "check_margin", "check_spacing"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"sampling {name} must be >= 0, got {getattr(self, name)!r}")

    @staticmethod
    def field_names() -> tuple[str, ...]:
        return tuple(f.name for f in fields(SamplingConfig))

    def override(self, changes: dict) -> SamplingConfig:
        """A copy with ``changes`` (only fields of this config; None values are left out)."""
        unknown = set(changes) - set(self.field_names())
        if unknown:
            raise ValueError(f"not sampling settings: {', '.join(sorted(unknown))}")
        return replace(self, **{k: v for k, v in changes.items() if v is not None})


def split_config(d: dict) -> tuple[dict, dict]:
    """A ``cascade.json`` config of the first layout (sampling fields inside) -> ``(what the
    cascade is, how it samples)``."""
    names = set(SamplingConfig.field_names())
    return {k: v for k, v in d.items() if k not in names}, {
        k: v for k, v in d.items() if k in names
    }


def make_scheduler(cfg: CascadeConfig, sampling: SamplingConfig, steps: int | None = None):
    s = SAMPLERS[sampling.sampler](cfg.n_train_steps, cfg.schedule, cfg.prediction)
    s.set_timesteps(steps or sampling.sample_steps)
    return s


class Cascade:
    """The trained levels and the sampling procedure. ``models[k]`` is level ``k`` (1-based)."""

    def __init__(
        self,
        cfg: CascadeConfig,
        models: dict[int, Denoiser] | None = None,
        device: str | torch.device = "cpu",
        sampling: SamplingConfig | None = None,
    ):
        self.cfg = cfg
        self.sampling = sampling or SamplingConfig()
        self.device = torch.device(device)
        self.models = models or {
            k: Denoiser(cfg.denoiser_config(k)) for k in range(1, cfg.levels + 1)
        }
        for m in self.models.values():
            m.to(self.device).eval()
        self.normalizer = Normalizer(cfg.lower, cfg.upper, self.device)

    def with_sampling(self, sampling: SamplingConfig) -> Cascade:
        """The same trained levels, sampling another way (nothing is copied)."""
        return Cascade(self.cfg, self.models, self.device, sampling)

    # normalisation to [-1, 1] by the robot's limits
    def norm(self, q: torch.Tensor) -> torch.Tensor:
        return self.normalizer.norm(q)

    def denorm(self, x: torch.Tensor) -> torch.Tensor:
        return self.normalizer.denorm(x)

    # -----------------------------------------------------------------------------------------
    # sampling
    # -----------------------------------------------------------------------------------------

    def _sample(
        self,
        k: int,
        feat: torch.Tensor,
        q: torch.Tensor,
        first: torch.Tensor,
        last: torch.Tensor,
        ref: torch.Tensor | None,
        gen: torch.Generator,
        steps: int | None = None,
        guide=None,
        intermediates: bool = False,
    ):
        from cdmp.diffusion.samplers import sample

        model = self.models[k]
        h = self.cfg.horizon(k)
        b = q.shape[0]
        mask = torch.zeros(b, h, self.cfg.state_dim, dtype=torch.bool, device=self.device)
        mask[:, 0] = True
        mask[:, -1] = True
        values = torch.zeros(b, h, self.cfg.state_dim, device=self.device)
        values[:, 0] = first
        values[:, -1] = last
        sched = make_scheduler(self.cfg, self.sampling, steps)
        return sample(
            lambda x, t: model(x, t, feat, q, ref),
            sched,
            (b, h, self.cfg.state_dim),
            gen,
            mask,
            values,
            self.device,
            intermediates=intermediates,
            guide=guide,
        )

    @property
    def _lower_steps(self) -> int | None:
        """Denoising steps below the top level (None: ``sample_steps``)."""
        return self.sampling.lower_steps or None

    @torch.no_grad()
    def encode(self, obs: torch.Tensor) -> dict[int, torch.Tensor]:
        """Observation ``(P, S, S)`` -> per-level features ``{k: (P, obs_dim)}`` (once)."""
        obs = obs.to(self.device)
        return {k: m.encode_obs(obs) for k, m in self.models.items()}

    def sample_top(
        self,
        feats: dict[int, torch.Tensor],
        start: torch.Tensor,
        goal: torch.Tensor,
        n: int,
        gen: torch.Generator,
        guide=None,
        steps: int | None = None,
        intermediates: bool = False,
    ):
        """``start, goal (P, D)`` normalised -> ``(P * n, H_K, D)`` (``n`` candidates each)."""
        k = self.cfg.levels
        feat = feats[k].repeat_interleave(n, 0)
        s, g = start.repeat_interleave(n, 0), goal.repeat_interleave(n, 0)
        with torch.no_grad():  # a guide turns gradients on for itself
            return self._sample(
                k, feat, torch.cat([s, g], -1), s, g, None, gen, steps, guide, intermediates
            )

    @torch.no_grad()
    def refine(
        self, k: int, coarse: torch.Tensor, feat: torch.Tensor, gen: torch.Generator
    ) -> torch.Tensor:
        """Level ``k`` below the top: ``coarse (B, L, D)`` of level ``k + 1`` with per-row
        features ``feat (B, obs_dim)`` -> ``(B, (L - 1) * r + 1, D)``."""
        r = self.cfg.steps[k] // self.cfg.steps[k - 1]
        if self.cfg.lower_mode == "subgoals":  # Hierarchical Diffuser: between sub-goals
            b, n = coarse.shape[:2]
            first = coarse[:, :-1].reshape(b * (n - 1), -1)
            last = coarse[:, 1:].reshape(b * (n - 1), -1)
            out = self._sample(
                k,
                feat.repeat_interleave(n - 1, 0),
                torch.cat([first, last], -1),
                first,
                last,
                None,
                gen,
                self._lower_steps,
            )
            return stitch(out.reshape(b, n - 1, r + 1, -1))
        win = coarse_windows(coarse)  # (B, W, 3, D)
        b, w = win.shape[:2]
        flat = win.reshape(b * w, 3, -1)
        ref = densify(flat, r)
        first, last = flat[:, 0], flat[:, 2]
        out = self._sample(
            k, feat.repeat_interleave(w, 0), torch.cat([first, last], -1), first, last, ref, gen,
            self._lower_steps,
        )  # fmt: skip
        return stitch(out.reshape(b, w, 2 * r + 1, -1))

    @torch.no_grad()
    def refine_segments(
        self,
        feat: torch.Tensor,
        first: torch.Tensor,
        last: torch.Tensor,
        ref: torch.Tensor,
        gen: torch.Generator,
    ) -> torch.Tensor:
        """The lowest level on arbitrary windows (plan repair): sub-goals ``first, last (B, D)``
        and a reference ``(B, H_1, D)`` -> ``(B, H_1, D)``."""
        return self._sample(1, feat, torch.cat([first, last], -1), first, last, ref, gen)

    def plan_normalised(
        self,
        feats,
        start,
        goal,
        n: int,
        gen: torch.Generator,
        guide=None,
        top_n: int | None = None,
        screen=None,
        record=None,
    ):
        """All levels: ``(P * n, T + 1, D)`` normalised dense candidates.

        With ``screen`` (``coarse (M, H_K, D) -> scores (M,)``, lower is better) and
        ``top_n > n``, the top level samples ``top_n`` plans per problem (cheap: short
        horizon) and only the ``n`` best-scored ones are refined by the lower levels.
        ``record`` (a :class:`~cdmp.types.PlanRecord`): where the time of each level
        (``sample-L{k}``) and of the screen goes.
        """
        stage = record.stage if record is not None else _no_stage
        p = start.shape[0]
        m = top_n if (screen is not None and top_n and top_n > n) else n
        with stage(f"sample-L{self.cfg.levels}"):
            x = self.sample_top(feats, start, goal, m, gen, guide)
        if m > n:
            with stage("screen"):
                scores = torch.as_tensor(screen(x), dtype=torch.float32).reshape(p, m)
                keep = scores.argsort(dim=1, stable=True)[:, :n] + m * torch.arange(p)[:, None]
                x = x[keep.reshape(-1)]
        for k in range(self.cfg.levels - 1, 0, -1):
            with stage(f"sample-L{k}"):
                x = self.refine(k, x, feats[k].repeat_interleave(n, 0), gen)
        return x

    # -----------------------------------------------------------------------------------------
    # files
    # -----------------------------------------------------------------------------------------

    def save(self, path: str | os.PathLike) -> None:
        """``path/cascade.json`` (``config``: what it is, ``sampling``: how it samples) +
        ``path/level-k/{config.json, model.safetensors}``."""
        from cdmp.io import atomic_write_text
        from cdmp.training.loop import save_model

        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        for k, m in self.models.items():
            save_model(path / f"level-{k}", m, m.cfg.to_dict(), level=k)
        atomic_write_text(
            path / "cascade.json",
            json.dumps(
                {
                    "format": CASCADE_FORMAT,
                    "config": self.cfg.to_dict(),
                    "sampling": asdict(self.sampling),
                },
                indent=1,
            ),
        )

    @staticmethod
    def load(path: str | os.PathLike, device: str | torch.device = "cpu") -> Cascade:
        from cdmp.training.loop import load_state

        path = Path(path)
        cfg, scfg = read_configs(path)
        models = {}
        for k in range(1, cfg.levels + 1):
            m = Denoiser(cfg.denoiser_config(k))
            m.load_state_dict(load_state(path / f"level-{k}"))
            models[k] = m
        return Cascade(cfg, models, device, scfg)


def read_configs(path: str | os.PathLike) -> tuple[CascadeConfig, SamplingConfig]:
    """``path/cascade.json`` (a checkpoint folder, or the file) -> ``(what the cascade is,
    how it samples)``; the first layout, with both in ``config``, is read too."""
    from cdmp.io import InputError

    f = Path(path)
    f = f / "cascade.json" if f.is_dir() or not f.suffix else f
    if not f.exists():
        raise InputError(
            f, "not a cascade checkpoint (no cascade.json); train one with `cdmp train`"
        )
    meta = json.loads(f.read_text())
    if meta.get("format") != CASCADE_FORMAT:
        raise InputError(f, f"unknown format tag {meta.get('format')!r}", field="format")
    structure, sampling = split_config(meta["config"])
    sampling.update(meta.get("sampling", {}))
    try:
        return CascadeConfig(**structure), SamplingConfig(**sampling)
    except (TypeError, ValueError) as e:
        raise InputError(f, f"bad cascade config: {e}", field="config") from None
