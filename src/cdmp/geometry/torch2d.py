"""Differentiable 2D signed distance in torch (collision losses and guidance use it)."""

from __future__ import annotations

import torch


def sdf_torch(
    points: torch.Tensor,
    boxes: torch.Tensor,
    circles: torch.Tensor,
    box_mask: torch.Tensor | None = None,
    circle_mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Batched signed distance to a union of rotated boxes and circles.

    Args:
        points: ``(B, N, 2)``.
        boxes: ``(B, P, 6)`` packed as ``cx, cy, hx, hy, cos, sin`` (see ``shapes2d``).
        circles: ``(B, Q, 3)`` packed as ``cx, cy, r``.
        box_mask, circle_mask: ``(B, P)`` / ``(B, Q)`` bool, ``True`` for real (not padding)
            entries; padding is ignored.
    Returns:
        ``(B, N)``; a large positive value where a scene has no obstacle.
    """
    big = torch.finfo(points.dtype).max / 4
    out = torch.full(points.shape[:2], big, dtype=points.dtype, device=points.device)
    if boxes.shape[1]:
        d = points[:, :, None, :] - boxes[:, None, :, 0:2]  # (B, N, P, 2)
        c = boxes[:, None, :, 4]
        s = boxes[:, None, :, 5]
        lx = c * d[..., 0] + s * d[..., 1]
        ly = -s * d[..., 0] + c * d[..., 1]
        qx = lx.abs() - boxes[:, None, :, 2]
        qy = ly.abs() - boxes[:, None, :, 3]
        # sqrt with a floor: its gradient at 0 would be NaN
        outside = torch.sqrt(qx.clamp(min=0) ** 2 + qy.clamp(min=0) ** 2 + 1e-12) - 1e-6
        inside = torch.maximum(qx, qy).clamp(max=0)
        db = outside + inside
        if box_mask is not None:
            db = db.masked_fill(~box_mask[:, None, :], big)
        out = torch.minimum(out, db.min(dim=2).values)
    if circles.shape[1]:
        d = points[:, :, None, :] - circles[:, None, :, 0:2]
        dc = torch.sqrt((d**2).sum(-1) + 1e-12) - circles[:, None, :, 2]
        if circle_mask is not None:
            dc = dc.masked_fill(~circle_mask[:, None, :], big)
        out = torch.minimum(out, dc.min(dim=2).values)
    return out
