"""Cost guidance of diffusion sampling (EDMP-style), on the top level only: with the true
obstacle geometry for the ``edmp`` baseline and ``cascade --guidance gt|noisy``; with what the
robot observes (a distance field of the occupancy image) for the cascade's own sampling.

A guide maps the predicted clean sample ``x0_hat (B, H, D)`` (normalised) to a corrected one
by a gradient step on collision (hinge on the signed distance minus radius and clearance, at
states and motion midpoints) plus smoothness costs. Per-row clearances and weights let one
batch hold an ensemble of guides on separate sub-batches.
"""

from __future__ import annotations

import numpy as np
import torch

from cdmp.geometry.shapes2d import Scene2D
from cdmp.geometry.torch2d import sdf_torch


def collision_guide(
    problem,
    cascade,
    radius: float,
    clearance,
    weight,
    smooth=0.0,
    noise: float = 0.0,
    generator: torch.Generator | None = None,
    iters: int = 1,
):
    """-> ``guide(x0_hat, t) -> x0_hat``. ``clearance``, ``weight``, ``smooth``: floats or
    per-row ``(B,)`` tensors. ``noise``: relative std of a random perturbation added to the
    gradient (the paper's "noisy guidance"; 1.0 = as large as the gradient itself)."""
    scene = Scene2D.from_obstacles(problem.obstacles)
    boxes = torch.tensor(scene.boxes, dtype=torch.float32)[None]
    circles = torch.tensor(scene.circles, dtype=torch.float32)[None]

    def col(v, b):
        v = torch.as_tensor(v, dtype=torch.float32)
        return (v.expand(b) if v.dim() == 0 else v).reshape(b, 1, 1)

    def guide(x0: torch.Tensor, t: int) -> torch.Tensor:
        b = x0.shape[0]
        c, w, sm = col(clearance, b)[:, :, 0], col(weight, b), col(smooth, b)
        x = x0.detach()
        for _ in range(iters):
            with torch.enable_grad():
                x = x.requires_grad_(True)
                wx = cascade.denorm(x)
                pts = torch.cat([wx, (wx[:, 1:] + wx[:, :-1]) / 2], dim=1)
                d = sdf_torch(pts, boxes.expand(b, -1, -1), circles.expand(b, -1, -1))
                cost = torch.relu(radius + c - d).sum(dim=1)
                cost = cost + sm[:, 0, 0] * ((x[:, 1:] - x[:, :-1]) ** 2).sum(dim=(1, 2))
                (g,) = torch.autograd.grad(cost.sum(), x)
            if noise > 0:
                scale = g.norm(dim=-1, keepdim=True).mean(dim=1, keepdim=True).clamp(min=1e-3)
                g = g + noise * scale * torch.randn(g.shape, generator=generator)
            x = (x - w * g).detach()
            x[:, 0], x[:, -1] = x0[:, 0], x0[:, -1]
        return x

    return guide


def guidance_factory(kind: str, weight: float = 0.02, clearance: float = 0.02, noise: float = 1.0):
    """For ``cascade --guidance``: ``"gt"`` (true-geometry gradient) or ``"noisy"`` (the same
    gradient with strong random perturbation)."""
    if kind not in ("gt", "noisy"):
        raise ValueError(f"guidance must be 'gt' or 'noisy', got {kind!r}")

    def make(problem, cascade, radius, generator):
        return collision_guide(
            problem,
            cascade,
            radius,
            clearance,
            weight,
            smooth=0.0,
            noise=noise if kind == "noisy" else 0.0,
            generator=generator,
        )

    return make


def edmp_guide(problem, cascade, radius: float, generator: torch.Generator | None = None):
    """EDMP's guide: an ensemble of collision guides with the true geometry over the
    cascade's candidates, two gradient steps each."""
    clr, w, sm = ensemble(cascade.sampling.candidates)
    return collision_guide(problem, cascade, radius, clr, w, sm, iters=2)


def guide_factory(kind: str):
    """``kind`` -> ``make(problem, cascade, radius, generator) -> guide``: ``"gt"``,
    ``"noisy"`` (:func:`guidance_factory`) or ``"edmp"`` (:func:`edmp_guide`)."""
    return edmp_guide if kind == "edmp" else guidance_factory(kind)


def ensemble(n: int, specs=((0.0, 0.01, 0.0), (0.02, 0.02, 0.05), (0.05, 0.04, 0.1))):
    """Per-row ``(clearance, weight, smooth)`` tensors for ``n`` candidates split into
    ``len(specs)`` sub-batches (EDMP's ensemble of cost guides)."""
    k = np.arange(n) % len(specs)
    spec = torch.tensor([specs[i] for i in k], dtype=torch.float32)
    return spec[:, 0], spec[:, 1], spec[:, 2]


def image_distance_field(img: np.ndarray, pixel: float) -> torch.Tensor:
    """Occupancy image ``(S, S)`` (row 0 = top) -> ``(S, S)`` signed distance in world units
    between pixel centres: to the nearest occupied pixel outside, minus the distance to the
    nearest free one inside (Euclidean distance transforms)."""
    from scipy.ndimage import distance_transform_edt

    occ = np.asarray(img) >= 0.5
    d = distance_transform_edt(~occ) - distance_transform_edt(occ)
    return torch.tensor(d * pixel, dtype=torch.float32)


def _rows_step(x0: torch.Tensor, weight: float, every: int, cost, dense: int) -> torch.Tensor:
    """One gradient step of ``cost(points (B, P, D)) -> scalar`` on every ``every``-th row of
    coarse plans ``x0 (B, H, D)`` (normalised), the cost asked at ``dense`` points per motion;
    the ends stay where they are."""
    b = x0.shape[0]
    w = torch.zeros(b, 1, 1)
    w[::every] = weight
    s = torch.linspace(0, 1, dense + 1)[:-1]
    with torch.enable_grad():
        x = x0.detach().requires_grad_(True)
        seg = x[:, :-1, None] + s[None, None, :, None] * (x[:, 1:] - x[:, :-1])[:, :, None]
        (g,) = torch.autograd.grad(cost(seg.reshape(b, -1, x.shape[-1])), x)
    out = (x0 - w * g).detach()
    out[:, 0], out[:, -1] = x0[:, 0], x0[:, -1]
    return out


def observed_guide(
    img: np.ndarray,
    cascade,
    radius: float,
    clearance: float,
    weight: float,
    every: int = 2,
    dense: int = 8,
):
    """A collision guide from the observation alone (no true geometry): one gradient step on
    the hinge ``radius + clearance - d`` of the image's distance field (bilinear), summed over
    ``dense`` points per motion of the coarse plan, on every ``every``-th row of the batch
    (the other rows sample as the model alone would, and the screen picks among both).
    ``img (S, S)`` covers the cascade's limits (``cfg.lower``, ``cfg.upper``).
    -> ``guide(x0_hat (B, H, 2), t) -> x0_hat``."""
    import torch.nn.functional as F

    lo, hi = np.asarray(cascade.cfg.lower), np.asarray(cascade.cfg.upper)
    field = image_distance_field(img, float((hi - lo).mean()) / img.shape[0])[None, None]

    def cost(pts: torch.Tensor) -> torch.Tensor:
        # normalised: x right, y up; the image's rows go down
        grid = torch.stack([pts[..., 0], -pts[..., 1]], dim=-1)[:, None]
        d = F.grid_sample(
            field.expand(len(pts), -1, -1, -1), grid, "bilinear", "border", align_corners=False
        )
        return torch.relu(radius + clearance - d).sum()

    return lambda x0, t: _rows_step(x0, weight, every, cost, dense)


def observed_cloud_guide(
    field,
    cascade,
    robot,
    clearance: float,
    weight: float,
    every: int = 2,
    dense: int = 4,
):
    """:func:`observed_guide` for a robot that sees a point cloud (the Panda): one gradient
    step on the squared hinge ``clearance - (d - r)`` of each collision sphere (radius ``r``)
    against ``field``, the distance ``d`` to the observed obstacle points (a
    :class:`~cdmp.cascade.refine.DistanceField`, ``field_for`` the observation), the spheres
    placed by the differentiable kinematics at ``dense`` points per motion of the coarse plan,
    on every ``every``-th row of the batch. ``weight``: the step, in normalised units per
    metre² of hinge. -> ``guide(x0_hat (B, H, D), t) -> x0_hat``."""
    spheres = robot.model.torch_spheres
    r = spheres.s_local[:, 3].float()

    def cost(pts: torch.Tensor) -> torch.Tensor:
        centres = spheres.centres(cascade.denorm(pts))  # (B, P, S, 3)
        return torch.relu(clearance - (field(centres) - r)).pow(2).sum()

    return lambda x0, t: _rows_step(x0, weight, every, cost, dense)
