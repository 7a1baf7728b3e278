"""Using every core: the batch is split over devices, and on a CPU each core can be one.

XLA runs one computation on one CPU device mostly on one thread, so a batch of
rollouts uses one core unless it is sharded.  :func:`use_host_cores` makes JAX
expose one CPU device per core (it must run before JAX first touches a
device); :func:`batch_sharding` gives the sharding that splits a leading batch
axis over all devices.  :func:`jaxarm.evaluate_batch` and the tuner use them.
"""

from __future__ import annotations

import os
from typing import Optional

import jax
import numpy as np


def use_host_cores(n: Optional[int] = None) -> bool:
    """Expose ``n`` (default: all cores) CPU devices; False if JAX is already initialised.

    Leaves an explicit user setting (``--xla_force_host_platform_device_count``
    in XLA_FLAGS, or jax_num_cpu_devices) alone.
    """
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        return False
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return True
    n = n or os.cpu_count() or 1
    if n < 1:
        raise ValueError(f"n must be >= 1 (got {n})")
    try:
        if jax.config.jax_num_cpu_devices in (-1, None, 1):
            jax.config.update("jax_num_cpu_devices", int(n))
    except AttributeError:  # older JAX
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={n}").strip()
    return True


def batch_sharding(batch: int, devices=None, axis: int = 0):
    """NamedSharding that splits array axis ``axis`` (of length ``batch``) over ``devices``
    (default all), or None where there is one device or the batch does not divide evenly."""
    devices = list(jax.devices() if devices is None else devices)
    if len(devices) < 2 or batch % len(devices):
        return None
    mesh = jax.sharding.Mesh(np.asarray(devices), ("batch",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(*([None] * axis), "batch"))
