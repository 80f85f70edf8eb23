"""cdmp: neural motion planning with cascaded diffusion models."""

__version__ = "0.1.0"
