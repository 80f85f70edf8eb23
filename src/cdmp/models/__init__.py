"""Networks: temporal U-Net, observation and configuration encoders, the denoiser."""

from cdmp.models.denoiser import Denoiser, DenoiserConfig
from cdmp.models.encoders import ConfigEncoder, ImageEncoder, PointNet2Encoder
from cdmp.models.unet import TemporalUnet

__all__ = [
    "ConfigEncoder",
    "Denoiser",
    "DenoiserConfig",
    "ImageEncoder",
    "PointNet2Encoder",
    "TemporalUnet",
]
