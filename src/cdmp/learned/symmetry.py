"""The eight symmetries of a square 2D frame (the dihedral group D4: four rotations by
quarter turns, each with or without a mirror), applied alike to normalised states and to
the top-down images of the same scenes, for training on more maps than were drawn.

A disk robot's problem turned or mirrored is another problem of the same kind, solved by the
expert's plan turned or mirrored the same way: an exact symmetry wherever the frame is a
square centred at the origin in normalised units (any square workspace) and the image's
pixel centres lie symmetric about its middle (always: they are cell centres of a regular
grid). Element ``g`` (0..7) maps a normalised state ``u (2,)`` to ``M[g] @ u``; ``M[0]`` is
the identity.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch

SYMMETRIES = ("none", "d4")


def _matrices() -> np.ndarray:
    """``(8, 2, 2)``: the quarter turns ``R^k`` (k = 0..3), then each after a mirror in x."""
    r = np.array([[0.0, -1.0], [1.0, 0.0]])
    mirror = np.array([[-1.0, 0.0], [0.0, 1.0]])
    out = []
    for m in (np.eye(2), mirror):
        for k in range(4):
            out.append(np.linalg.matrix_power(r, k) @ m)
    return np.stack(out)


D4 = _matrices()


def check_frame(lower, upper, obs: str, where: str = "augment") -> None:
    """Refuse the symmetries where they are not exact: states other than 2D, a frame that
    is not square, or an observation other than an image."""
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    if lo.shape != (2,) or obs != "image":
        raise ValueError(f"{where}: the D4 symmetries are for 2D states seen as images")
    span = hi - lo
    if not np.isclose(span[0], span[1]):
        raise ValueError(
            f"{where}: the D4 symmetries need a square frame (spans {span[0]:g} and "
            f"{span[1]:g}): a quarter turn would change the problem"
        )


def _pixel_centres(size: int) -> np.ndarray:
    """``(S, S, 2)``: normalised coordinates of the pixel centres, row 0 at the top (largest
    y), column 0 at the left (smallest x), as :func:`~cdmp.geometry.render_occupancy`."""
    c = -1.0 + (np.arange(size) + 0.5) * 2.0 / size
    x = np.broadcast_to(c[None, :], (size, size))
    y = np.broadcast_to(-c[:, None], (size, size))
    return np.stack([x, y], axis=-1)


@lru_cache(maxsize=8)
def image_index(size: int) -> torch.Tensor:
    """``(8, S * S)`` long: for each element, the flat source pixel of every target pixel,
    so that ``image'[p] = image[index[g, p]]`` (the scene seen after ``g``)."""
    c = _pixel_centres(size).reshape(-1, 2)
    out = np.empty((8, size * size), np.int64)
    for g, m in enumerate(D4):
        src = c @ m  # M^{-1} c = M^T c for an orthogonal M (rows of c: c^T M)
        col = np.rint((src[:, 0] + 1.0) * size / 2.0 - 0.5).astype(np.int64)
        row = np.rint((1.0 - src[:, 1]) * size / 2.0 - 0.5).astype(np.int64)
        out[g] = row * size + col
    return torch.from_numpy(out)


def apply_states(x: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """Normalised states ``x (B, ..., 2)``, one element ``g (B,)`` each -> ``M[g] x``."""
    m = torch.as_tensor(D4, dtype=x.dtype, device=x.device)[g.to(x.device)]  # (B, 2, 2)
    shape = x.shape
    y = x.reshape(shape[0], -1, 2) @ m.transpose(1, 2)
    return y.reshape(shape)


def undo_states(x: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """The inverse of :func:`apply_states`: ``M[g]^T x``."""
    m = torch.as_tensor(D4, dtype=x.dtype, device=x.device)[g.to(x.device)]
    shape = x.shape
    return (x.reshape(shape[0], -1, 2) @ m).reshape(shape)


def apply_images(img: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """Images ``(P, S, S)``, one element ``g (P,)`` each -> the images of the scenes after
    ``g`` (exact: pixels are permuted, none resampled)."""
    p, s = img.shape[0], img.shape[-1]
    idx = image_index(s).to(img.device)[g.to(img.device)]  # (P, S*S)
    return img.reshape(p, s * s).gather(1, idx).reshape(img.shape)
