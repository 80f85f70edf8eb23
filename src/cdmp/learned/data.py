"""An expert dataset in memory for training any learned planner: normalised plans, the
observations a model sees (images, or clouds sampled afresh each time), and the true
geometry of every row for a collision loss."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from cdmp.data.normalize import Normalizer
from cdmp.geometry.torch2d import sdf_torch
from cdmp.io import atomic_path
from cdmp.learned.observe import observe_points_rows


class TrainingData:
    """An expert dataset in memory, normalised, with rendered observations.

    ``traj (N, T + 1, D)`` float32 in [-1, 1]; ``images (N, S, S)`` uint8; obstacle tensors
    for the collision loss (world units): ``boxes (N, P, 6)``, ``circles (N, Q, 3)`` + masks.
    """

    def __init__(
        self,
        dataset,
        cfg,
        limit: int | None = None,
        rows: np.ndarray | None = None,
        states: int | None = None,
    ):
        """``cfg``: the model's config, read for its observation (``obs``, ``image_size``,
        ``n_scene_points``, ``n_robot_points``) and its limits (``lower``, ``upper``);
        ``states``: the plan length the model expects (checked), or None."""
        n = len(dataset)
        rows = np.arange(n if limit is None else min(n, limit)) if rows is None else rows
        traj = dataset.column("trajectory")[rows]
        if states is not None and traj.shape[1] != states:
            raise ValueError(
                f"dataset plans have {traj.shape[1]} states, the model expects {states}"
            )
        self.normalizer = Normalizer(cfg.lower, cfg.upper)
        self.traj = torch.tensor(self.normalizer.norm(traj), dtype=torch.float32)
        self.rows = rows
        self.cfg = cfg
        if cfg.obs == "image":
            self._init_image(dataset, rows, cfg)
        else:
            self._init_points(dataset, rows)

    def _init_image(self, dataset, rows, cfg):
        self.images = torch.from_numpy(_images(dataset, cfg.image_size)[rows])
        b = dataset.column("boxes")[rows]
        nb = dataset.column("n_boxes")[rows]
        c = dataset.column("circles")[rows]
        nc = dataset.column("n_circles")[rows]
        packed = np.zeros(b.shape[:2] + (6,))
        packed[..., :2] = b[..., :2]
        packed[..., 2:4] = b[..., 2:4] / 2
        packed[..., 4] = np.cos(b[..., 4])
        packed[..., 5] = np.sin(b[..., 4])
        self.boxes = torch.tensor(packed, dtype=torch.float32)
        self.box_mask = torch.from_numpy(np.arange(b.shape[1])[None] < nb[:, None])
        self.circles = torch.tensor(c, dtype=torch.float32)
        self.circle_mask = torch.from_numpy(np.arange(c.shape[1])[None] < nc[:, None])

    def _init_points(self, dataset, rows):
        from cdmp.geometry.shapes3d import pack_rows
        from cdmp.robots.panda.collision import SphereModel  # numba: for the Panda only

        keys = ("cuboids", "n_cuboids", "cylinders", "n_cylinders", "spheres", "n_spheres")
        self.arrays = {k: dataset.column(k)[rows] for k in keys}
        self.starts = dataset.column("start")[rows]
        self.packed = pack_rows(*(self.arrays[k] for k in keys))
        self.spheres = SphereModel()

    def __len__(self) -> int:
        return len(self.traj)

    def loss_to(self, device) -> None:
        """The true geometry that :meth:`hinge` reads onto ``device`` (once, before training:
        the loss indexes it by the batch's rows there). What batches are drawn from (plans,
        images, clouds) stays on the CPU, where loader workers read it."""
        if self.cfg.obs == "image":
            for k in ("boxes", "circles", "box_mask", "circle_mask"):
                setattr(self, k, getattr(self, k).to(device))
        else:
            self.packed = {k: v.to(device) for k, v in self.packed.items()}
            self.spheres = self.spheres.to(device)

    def denorm(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised states ``(..., D)`` in [-1, 1] -> world units."""
        return self.normalizer.denorm(x)

    def image(self, idx) -> torch.Tensor:
        return self.images[idx].float() / 255.0

    def obs(self, idx, rng: np.random.Generator) -> torch.Tensor:
        """Observations of rows ``idx``: images ``(P, S, S)`` or labelled clouds
        ``(P, N, 4)`` (sampled afresh: a new view of the same scene every time)."""
        if self.cfg.obs == "image":
            return self.image(idx)
        idx = np.asarray(idx)
        clouds = observe_points_rows(
            {k: v[idx] for k, v in self.arrays.items()},
            self.starts[idx],
            rng,
            self.cfg.n_scene_points,
            self.cfg.n_robot_points,
        )
        return torch.tensor(clouds, dtype=torch.float32)

    def hinge(
        self, x: torch.Tensor, rows: torch.Tensor, radius: float, margin: float,
        expert: torch.Tensor | None = None,
    ) -> torch.Tensor:  # fmt: skip
        """Mean penetration hinge of states and motion midpoints ``x (B, H, D)`` (world units)
        against rows' true obstacles -> ``(B,)``. With the ``expert``'s plan ``(B, H, D)``
        of the same rows, no point is asked for more clearance than the expert has there
        (per sphere): the expert's own plan costs nothing, wherever it runs closer than the
        margin (near contact, or planned against another model of the robot than this
        loss's spheres)."""
        d, need = self._clearance(x, rows, radius, margin)
        if expert is not None:
            with torch.no_grad():
                de, _ = self._clearance(expert, rows, radius, margin)
            need = torch.minimum(need, de)
        pen = F.relu(need - d)
        return pen.mean(dim=1) if self.cfg.obs == "image" else pen.sum(-1).mean(dim=1)

    def _clearance(self, x, rows, radius: float, margin: float):
        """Distances of the robot to the rows' obstacles at the states and motion midpoints
        of ``x (B, H, D)`` -> ``(distance, what the hinge asks of it)``: ``(B, M)`` for a
        disk (its centre's signed distance; radius + margin), ``(B, M, S)`` for the Panda's
        spheres (their centres'; each radius + margin)."""
        pts = torch.cat([x, (x[:, 1:] + x[:, :-1]) / 2], dim=1)
        if self.cfg.obs == "image":
            d = sdf_torch(
                pts,
                self.boxes[rows],
                self.circles[rows],
                self.box_mask[rows],
                self.circle_mask[rows],
            )
            return d, torch.full_like(d, radius + margin)
        from cdmp.geometry.shapes3d import sdf_torch_rows

        w = self.spheres.centres(pts.double()).float()  # (B, M, S, 3)
        b, m, n_s, _ = w.shape
        packed = {k: v[rows] for k, v in self.packed.items()}
        d = sdf_torch_rows(w.reshape(b, m * n_s, 3), packed).reshape(b, m, n_s)
        r = self.spheres.s_local[:, 3].float()
        return d, (r + margin).expand_as(d)


def _images(dataset, size: int) -> np.ndarray:
    """Top-down images of every row, uint8, cached beside the dataset (rendering 40k scenes
    takes a while; the cache is written atomically)."""
    from cdmp.geometry import Scene2D, render_occupancy

    cache = Path(dataset.path) / f"images-{size}.npy"
    if cache.exists():
        imgs = np.load(cache)
        if len(imgs) == len(dataset):
            return imgs
    bounds = dataset.domain.config.bounds
    boxes, nb = dataset.column("boxes"), dataset.column("n_boxes")
    circles, nc = dataset.column("circles"), dataset.column("n_circles")
    out = np.empty((len(dataset), size, size), np.uint8)
    for i in range(len(dataset)):
        b = boxes[i, : nb[i]]
        packed = np.c_[b[:, :2], b[:, 2:4] / 2, np.cos(b[:, 4]), np.sin(b[:, 4])]
        scene = Scene2D(packed.reshape(-1, 6), circles[i, : nc[i]].reshape(-1, 3))
        out[i] = np.round(render_occupancy(scene, bounds, size) * 255)
    with atomic_path(cache) as tmp:
        np.save(tmp, out)
    return out
