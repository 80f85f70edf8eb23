"""Observations of 2D scenes: surface point clouds and top-down occupancy images."""

from __future__ import annotations

import numpy as np

from cdmp.geometry.shapes2d import Scene2D, sdf


def sample_surface_points(scene: Scene2D, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points on the obstacles' outlines, in proportion to perimeter -> ``(n, 2)``.

    An empty scene gives ``(0, 2)``.
    """
    boxes, circles = scene.boxes, scene.circles
    per = np.concatenate([4 * (boxes[:, 2] + boxes[:, 3]), 2 * np.pi * circles[:, 2]])
    if per.sum() <= 0 or n <= 0:
        return np.zeros((0, 2))
    which = rng.choice(len(per), size=n, p=per / per.sum())
    u = rng.random(n)
    out = np.empty((n, 2))
    nb_ = len(boxes)
    ib = which < nb_
    if ib.any():
        b = boxes[which[ib]]
        hx, hy = b[:, 2], b[:, 3]
        s = u[ib] * 4 * (hx + hy)  # arc length along the outline, counter-clockwise
        lx = np.empty_like(s)
        ly = np.empty_like(s)
        e1 = s < 2 * hx
        e2 = (~e1) & (s < 2 * hx + 2 * hy)
        e3 = (~e1) & (~e2) & (s < 4 * hx + 2 * hy)
        e4 = ~(e1 | e2 | e3)
        lx[e1], ly[e1] = -hx[e1] + s[e1], -hy[e1]
        t = s - 2 * hx
        lx[e2], ly[e2] = hx[e2], -hy[e2] + t[e2]
        t = s - 2 * hx - 2 * hy
        lx[e3], ly[e3] = hx[e3] - t[e3], hy[e3]
        t = s - 4 * hx - 2 * hy
        lx[e4], ly[e4] = -hx[e4], hy[e4] - t[e4]
        c, si = b[:, 4], b[:, 5]
        out[ib, 0] = b[:, 0] + c * lx - si * ly
        out[ib, 1] = b[:, 1] + si * lx + c * ly
    ic = ~ib
    if ic.any():
        c = circles[which[ic] - nb_]
        a = u[ic] * 2 * np.pi
        out[ic, 0] = c[:, 0] + c[:, 2] * np.cos(a)
        out[ic, 1] = c[:, 1] + c[:, 2] * np.sin(a)
    return out


def render_occupancy(
    scene: Scene2D, bounds: np.ndarray, size: int = 64, grow: float = 0.0
) -> np.ndarray:
    """Top-down image ``(size, size)`` float32 in [0, 1]: 1 = obstacle.

    Row 0 is the top (largest y), column 0 the left (smallest x), as an image is shown.
    Coverage is anti-aliased from the signed distance at pixel centres, so an obstacle thinner
    than a pixel still shows as a grey line instead of vanishing. ``grow``: the obstacles
    drawn that much larger (a distance; a check drawn so records the distance at more
    centres around each obstacle, see :class:`~cdmp.learned.observe.ImageChecker`).
    """
    lo, hi = np.asarray(bounds[0], float), np.asarray(bounds[1], float)
    px = (hi - lo) / size
    xs = lo[0] + (np.arange(size) + 0.5) * px[0]
    ys = hi[1] - (np.arange(size) + 0.5) * px[1]
    gx, gy = np.meshgrid(xs, ys)
    d = sdf(scene, np.stack([gx, gy], axis=-1)) - grow
    pix = float(px.mean())
    return np.clip(0.5 - d / pix, 0.0, 1.0).astype(np.float32)
