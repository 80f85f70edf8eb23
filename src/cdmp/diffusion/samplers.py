"""DDPM and DDIM samplers as parameter-free scheduler objects, apart from any network.

Interface (after diffusers): ``set_timesteps(n)``, ``step(model_output, t, x_t, generator)``,
``add_noise(x0, noise, t)``. ``prediction`` is ``"sample"`` (the network predicts x0) or
``"epsilon"`` (it predicts the noise). Trajectories are ``(B, H, D)``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from cdmp.diffusion.schedules import SCHEDULES


class _Scheduler:
    def __init__(
        self,
        n_train_steps: int = 100,
        schedule: str = "cosine",
        prediction: str = "sample",
        clip: float | None = 1.0,
    ):
        if prediction not in ("sample", "epsilon"):
            raise ValueError(f"prediction must be 'sample' or 'epsilon', got {prediction!r}")
        self.n_train_steps = n_train_steps
        self.prediction = prediction
        self.clip = clip
        self.alphas_cumprod = SCHEDULES[schedule](n_train_steps)
        self.timesteps = torch.arange(n_train_steps - 1, -1, -1)

    def _ab(self, t: torch.Tensor | int, like: torch.Tensor) -> torch.Tensor:
        t = torch.as_tensor(t, device=self.alphas_cumprod.device).long()
        ab = self.alphas_cumprod[t.clamp(min=0)]
        ab = torch.where(t < 0, torch.ones_like(ab), ab)  # "step -1" is the clean data
        ab = ab.to(like.device, like.dtype)
        return ab.reshape(-1, *([1] * (like.dim() - 1))) if ab.dim() else ab

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Forward process: ``x_t = sqrt(ab_t) x0 + sqrt(1 - ab_t) noise``; ``t (B,)``."""
        ab = self._ab(t, x0)
        return ab.sqrt() * x0 + (1 - ab).sqrt() * noise

    def predict_x0(self, out: torch.Tensor, x_t: torch.Tensor, t) -> torch.Tensor:
        if self.prediction == "sample":
            x0 = out
        else:
            ab = self._ab(t, x_t)
            x0 = (x_t - (1 - ab).sqrt() * out) / ab.sqrt()
        return x0.clamp(-self.clip, self.clip) if self.clip else x0

    def set_timesteps(self, n: int) -> None:
        """Use ``n`` evenly spaced steps of the ``n_train_steps`` (descending)."""
        n = max(1, min(n, self.n_train_steps))
        ts = torch.linspace(self.n_train_steps - 1, 0, n).round().long()
        self.timesteps = torch.unique_consecutive(ts)

    def _terms(self, out: torch.Tensor, t: int, x_t: torch.Tensor):
        """What every sampler's step needs: ``(prev step, x0, ab_t, ab_prev)``."""
        prev = self.prev_timestep(t)
        return prev, self.predict_x0(out, x_t, t), self._ab(t, x_t), self._ab(prev, x_t)

    def prev_timestep(self, t: int) -> int:
        ts = self.timesteps.tolist()
        i = ts.index(int(t))
        return ts[i + 1] if i + 1 < len(ts) else -1


class DDPMScheduler(_Scheduler):
    """Ancestral sampling from the posterior q(x_prev | x_t, x0), strided steps allowed."""

    def step(
        self, out: torch.Tensor, t: int, x_t: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        prev, x0, ab_t, ab_p = self._terms(out, t, x_t)
        beta = 1 - ab_t / ab_p
        mean = (ab_p.sqrt() * beta / (1 - ab_t)) * x0 + (
            (1 - beta).sqrt() * (1 - ab_p) / (1 - ab_t)
        ) * x_t
        if prev < 0:
            return mean
        var = beta * (1 - ab_p) / (1 - ab_t)
        return mean + var.sqrt() * _noise(x_t, generator)


class DDIMScheduler(_Scheduler):
    """DDIM; ``eta = 0`` is deterministic given the initial noise."""

    def __init__(self, *args, eta: float = 0.0, **kwargs):
        super().__init__(*args, **kwargs)
        self.eta = eta

    def step(
        self, out: torch.Tensor, t: int, x_t: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        prev, x0, ab_t, ab_p = self._terms(out, t, x_t)
        eps = (x_t - ab_t.sqrt() * x0) / (1 - ab_t).sqrt()
        sigma = self.eta * ((1 - ab_p) / (1 - ab_t) * (1 - ab_t / ab_p)).clamp(min=0).sqrt()
        x = ab_p.sqrt() * x0 + (1 - ab_p - sigma**2).clamp(min=0).sqrt() * eps
        if self.eta > 0 and prev >= 0:
            x = x + sigma * _noise(x_t, generator)
        return x


def _noise(x: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    return torch.randn(x.shape, generator=generator, dtype=x.dtype).to(x.device)


SAMPLERS = {"ddpm": DDPMScheduler, "ddim": DDIMScheduler}


def sample(
    model: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    scheduler: _Scheduler,
    shape: tuple[int, ...],
    generator: torch.Generator | None = None,
    mask: torch.Tensor | None = None,
    values: torch.Tensor | None = None,
    device: str | torch.device = "cpu",
    intermediates: bool = False,
    guide: Callable[[torch.Tensor, int], torch.Tensor] | None = None,
):
    """Run the reverse process.

    Args:
        model: ``(x_t (B, H, D), t (B,)) -> model output``.
        shape: ``(B, H, D)``.
        mask, values: inpainting. Where ``mask`` (``(B, H, D)`` bool) is true the state is fixed
            to ``values`` at every step (start, goal, sub-goals).
        intermediates: also return ``[(t, x_t)]`` after every step.
        guide: optional ``(x0_hat, t) -> x0_hat`` correction (guidance) applied to the
            predicted clean sample before each step.
    Returns ``x0 (B, H, D)`` (and the intermediates).
    """
    x = torch.randn(shape, generator=generator, dtype=torch.float32).to(device)
    trace = []

    def fix(x):
        return torch.where(mask, values, x) if mask is not None else x

    x = fix(x)
    for t in scheduler.timesteps.tolist():
        tt = torch.full((shape[0],), t, dtype=torch.long, device=device)
        out = model(x, tt)
        if guide is not None:
            x0 = guide(scheduler.predict_x0(out, x, t), t)
            out = x0 if scheduler.prediction == "sample" else _eps_from_x0(scheduler, x0, x, t)
        x = fix(scheduler.step(out, t, x, generator))
        if intermediates:
            trace.append((t, x.clone()))
    return (x, trace) if intermediates else x


def _eps_from_x0(s: _Scheduler, x0, x_t, t):
    ab = s._ab(t, x_t)
    return (x_t - ab.sqrt() * x0) / (1 - ab).sqrt()
