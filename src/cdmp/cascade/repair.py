"""Plan repair: find the states and motions in collision (against what the robot observes),
group them into connected segments, widen each to the nearest valid states on both sides, and
re-run the lowest level there with those valid states as sub-goals and the invalid states as
the reference; splice the best of a few samples in. All windows go in one batch."""

from __future__ import annotations

import numpy as np
import torch

from cdmp.data.hierarchy import resample_index
from cdmp.learned.observe import violations
from cdmp.types import path_length


def invalid_segments(bad: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of ``True`` in ``bad (H,)`` -> ``[(first, last)]`` (inclusive)."""
    runs, i, n = [], 0, len(bad)
    while i < n:
        if bad[i]:
            j = i
            while j + 1 < n and bad[j + 1]:
                j += 1
            runs.append((i, j))
            i = j + 1
        else:
            i += 1
    return runs


def repair_windows(bad: np.ndarray, min_len: int) -> list[tuple[int, int]]:
    """Windows ``(a, b)`` whose ends are the nearest valid states around each invalid run
    (or the plan's own ends), at least ``min_len`` states long, overlapping ones merged."""
    n = len(bad)
    out: list[tuple[int, int]] = []
    for i0, i1 in invalid_segments(bad):
        a, b = max(0, i0 - 1), min(n - 1, i1 + 1)
        while b - a + 1 < min_len and (a > 0 or b < n - 1):
            if a > 0:
                a -= 1
            if b - a + 1 < min_len and b < n - 1:
                b += 1
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(b, out[-1][1]))
        else:
            out.append((a, b))
    return out


def reference_variants(
    ref: torch.Tensor, n: int, scale: float, gen: torch.Generator | None = None,
    away: torch.Tensor | None = None,
) -> torch.Tensor:  # fmt: skip
    """``n`` versions of a window's reference ``(H, D)``: the invalid states themselves first,
    then the same bent by a smooth bump (zero at the ends) of growing height (``scale``
    normalised units at most), to either side of the chord: in 2D along its normal, in more
    dimensions along directions drawn at random (``gen``) square to the chord, each taken
    both ways. The lowest level trusts its reference; bent ones let it find the way around
    an obstacle that the invalid states run through. ``away (H, D)``: a direction per state
    in which it gains clearance (:func:`cdmp.cascade.refine.clearance_descent`, normalised
    units); where it is given and not zero, half of the bends (the first) follow it, each
    state as far as its share of the largest, at growing heights, and the rest are bent as
    above."""
    h, d = ref.shape
    out = [ref]
    bump = torch.sin(torch.linspace(0, np.pi, h, dtype=ref.dtype))[:, None]
    if away is not None and float(away.norm(dim=-1).max()) > 1e-12:
        # the directions smoothed along the window (a neighbour's say), then scaled so that
        # the state that needs it most moves by the bend's height
        pad = torch.cat([away[:1], away, away[-1:]])
        smooth = (pad[:-2] + 2 * pad[1:-1] + pad[2:]) / 4
        smooth = smooth / smooth.norm(dim=-1).max().clamp(min=1e-12)
        along = n // 2
        for j in range(1, along + 1):
            out.append(ref + scale * j / along * bump * smooth.to(ref))
        if len(out) >= n:
            return torch.stack(out[:n])
        rest = reference_variants(ref, n - len(out) + 1, scale, gen)
        return torch.cat([torch.stack(out), rest[1:]])
    chord = ref[-1] - ref[0]
    length = float(chord.norm())
    fixed = None  # one direction for every bend: 2D, or no generator to draw with
    if d == 2 and length > 1e-9:
        fixed = torch.stack([-chord[1], chord[0]]) / length
    elif d == 2 or gen is None:
        fixed = torch.zeros(d, dtype=ref.dtype)
        fixed[0] = 1.0
    k = 1
    normal = fixed
    while len(out) < n:
        if k % 2 and fixed is None:  # a new direction for each pair of bends
            r = torch.randn(d, generator=gen, dtype=torch.float32).to(ref)
            if length > 1e-9:
                u = chord / length
                r = r - (r @ u) * u
            normal = r / r.norm().clamp(min=1e-12)
        amp = scale * ((k + 1) // 2) / max(1, n // 2)
        sign = 1.0 if k % 2 else -1.0
        out.append(ref + sign * amp * bump * normal)
        k += 1
    return torch.stack(out[:n])


def repair(
    cascade,
    traj: np.ndarray,
    checker,
    feat: torch.Tensor,
    gen: torch.Generator,
    samples: int = 8,
    rounds: int = 1,
    bend: float = 0.5,
    away=None,
) -> tuple[np.ndarray, dict]:
    """Repair ``traj (T + 1, D)`` (world units) -> ``(repaired (T + 1, D), info)``.

    ``feat (1, obs_dim)``: the lowest level's observation features of this problem.
    ``samples`` lowest-level samples per window, with references bent by up to ``bend``
    (normalised units); the one with the fewest violations, then the shortest, is spliced in
    when it has fewer violations than what it replaces. ``away``: a callable that gives the
    directions ``(M, D)`` in which states ``(M, D)`` (world units) gain clearance
    (:func:`cdmp.cascade.refine.clearance_descent`); half of the bends follow them (see
    :func:`reference_variants`).
    """
    h1 = cascade.cfg.horizon(1)
    info = {"rounds": 0, "windows": 0}
    traj = np.asarray(traj, dtype=np.float64).copy()
    for _ in range(rounds):
        bad = violations(checker, traj)
        if not bad.any():
            break
        wins = repair_windows(bad, h1)
        info["rounds"] += 1
        info["windows"] += len(wins)
        x = cascade.norm(torch.as_tensor(traj, dtype=torch.float32, device=cascade.device))
        firsts, lasts, refs = [], [], []
        for a, b in wins:
            firsts.append(x[a])
            lasts.append(x[b])
            refs.append(resample_index(x[None, a : b + 1], h1)[0])
        first = torch.stack(firsts).repeat_interleave(samples, 0)
        last = torch.stack(lasts).repeat_interleave(samples, 0)
        aways = [None] * len(refs)
        if away is not None:  # a step along the descent in world units, in normalised ones
            per = cascade.norm(x.new_ones(x.shape[1])) - cascade.norm(x.new_zeros(x.shape[1]))
            world = cascade.denorm(torch.cat(refs)).cpu().numpy().astype(np.float64)
            down = torch.as_tensor(away(world), dtype=x.dtype, device=x.device) * per
            aways = list(down.split([len(r) for r in refs]))
        ref = torch.cat([reference_variants(r, samples, bend, gen, w) for r, w in zip(refs, aways)])
        out = cascade.refine_segments(feat.expand(len(first), -1), first, last, ref, gen)
        out = cascade.denorm(out).cpu().numpy().astype(np.float64)
        splice_best(traj, wins, out, samples, checker)
    info["violations_after"] = int(violations(checker, traj).sum())
    return traj, info


def replan(
    cascade,
    traj: np.ndarray,
    checker,
    feats: dict[int, torch.Tensor],
    gen: torch.Generator,
    width: int,
    candidates: int,
    top_candidates: int | None = None,
    screen=None,
) -> tuple[np.ndarray, dict]:
    """Repair one level up: each invalid run of ``traj (T + 1, D)`` (world units) that the
    lowest level could not mend is widened to at least ``width`` states, and the *whole
    cascade* plans the sub-problem between the valid states at its ends (they become its
    start and goal), so the way around an obstacle may change, not only bend. The sub-plans
    (``candidates`` per window, screened from ``top_candidates`` like a plan) are resampled
    to the window's length; the best is spliced in when it has fewer violations.

    ``feats``: the observation features of this problem per level ``{k: (1, obs_dim)}``.
    -> ``(trajectory (T + 1, D), {"replanned": windows tried, "replaced": spliced})``.
    """
    traj = np.asarray(traj, dtype=np.float64).copy()
    bad = violations(checker, traj)
    info = {"replanned": 0, "replaced": 0}
    if not bad.any():
        return traj, info
    wins = repair_windows(bad, width)
    x = cascade.norm(torch.as_tensor(traj, dtype=torch.float32, device=cascade.device))
    first = torch.stack([x[a] for a, _ in wins])
    last = torch.stack([x[b] for _, b in wins])
    sub = {k: f.expand(len(wins), -1) for k, f in feats.items()}
    out = cascade.plan_normalised(
        sub, first, last, candidates, gen, top_n=top_candidates, screen=screen
    )
    out = cascade.denorm(out).cpu().numpy().astype(np.float64)
    info["replanned"] = len(wins)
    info["replaced"] = splice_best(traj, wins, out, candidates, checker)
    return traj, info


def splice_best(
    traj: np.ndarray, wins: list[tuple[int, int]], out: np.ndarray, n: int, checker
) -> int:
    """Splice into ``traj (H, D)`` (in place), for each window ``wins[w] = (a, b)``, the best
    of its ``n`` samples ``out[w * n : (w + 1) * n] (., L, D)`` resampled to ``b - a + 1``
    states with its ends pinned to ``traj[a], traj[b]``: the fewest violations, then the
    shortest; only when it has fewer violations than what it replaces. -> windows replaced."""
    replaced = 0
    for w, (a, b) in enumerate(wins):
        best, best_key = None, None
        for s in range(n):
            seg = resample_index(torch.as_tensor(out[w * n + s][None]), b - a + 1)[0].numpy()
            seg[0], seg[-1] = traj[a], traj[b]
            key = (int(violations(checker, seg).sum()), path_length(seg))
            if best is None or key < best_key:
                best, best_key = seg, key
        if best_key[0] < int(violations(checker, traj[a : b + 1]).sum()):
            traj[a : b + 1] = best
            replaced += 1
    return replaced
