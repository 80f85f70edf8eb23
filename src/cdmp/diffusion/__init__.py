"""Noise schedules, DDPM/DDIM schedulers (no parameters) and the sampling loop."""

from cdmp.diffusion.samplers import SAMPLERS, DDIMScheduler, DDPMScheduler, sample
from cdmp.diffusion.schedules import SCHEDULES, cosine_schedule, linear_schedule

__all__ = [
    "SAMPLERS",
    "SCHEDULES",
    "DDIMScheduler",
    "DDPMScheduler",
    "cosine_schedule",
    "linear_schedule",
    "sample",
]
