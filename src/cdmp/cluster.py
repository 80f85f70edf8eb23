"""Ray, the optional cluster engine (``pip install 'cdmp[cluster]'``): joined once, lazily."""

from __future__ import annotations

import os

from cdmp.io import InputError


def connect_ray(address: str, workers: int | None = None):
    """The ``ray`` module, joined to the cluster at ``address`` or (``"local"``) to a local
    one of ``workers`` CPUs (all cores by default); an input error naming ``--ray`` when the
    extra is not installed."""
    try:
        import ray
    except ImportError:
        raise InputError(
            None, "Ray is not installed: pip install 'cdmp[cluster]'", field="--ray"
        ) from None
    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False,
                     log_to_driver=False)  # fmt: skip
        else:
            ray.init(address=address, log_to_driver=False)
    return ray
