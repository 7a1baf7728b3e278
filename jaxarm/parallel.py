"""Using the host CPU well: code-generation flags, and the batch split over its cores.

:func:`set_cpu_flags` (run when jaxarm is imported) asks XLA for the CPU code
generation that vectorises the rollout's loops over the batch.  XLA splits
the loops of one computation on one CPU device over threads but synchronises
after each loop, and a rollout step is a dozen short loops, so a batch sharded
over one device per core runs faster: :func:`use_host_cores` makes JAX expose
one CPU device per core (it must run before JAX first touches a device), and
:func:`batch_sharding` gives the sharding that splits a batch axis over the
devices.  :func:`jaxarm.evaluate_batch`, the tuner and the experiments use them.
"""

from __future__ import annotations

import os
from typing import Optional

import jax
import numpy as np


# XLA CPU code-generation flags the rollout is measured with (experiments/bench.py):
# 512-bit vectors where the CPU has them (XLA's default is 256), and XLA's
# elemental loop emitter, which vectorises the rollout's fused loops over the
# batch where the newer fusion emitters (the default since jaxlib 0.5) leave
# them scalar -- about 9x on the benchmark.  An unknown flag aborts XLA, so
# they are only set for the jaxlib versions they were checked on.
CPU_FLAGS = ("--xla_cpu_prefer_vector_width=512", "--xla_cpu_use_fusion_emitters=false")
CPU_FLAGS_CHECKED_ON = ((0, 10),)


def _jaxlib_minor():
    import jaxlib

    try:
        return tuple(int(p) for p in jaxlib.__version__.split(".")[:2])
    except (AttributeError, ValueError):
        return None


def set_cpu_flags() -> bool:
    """Add :data:`CPU_FLAGS` to XLA_FLAGS; False if JAX is already initialised or they do not apply.

    ``import jaxarm`` calls it, so rollouts are compiled with them unless JAX
    was started before jaxarm was imported, the jaxlib version is not one they
    were checked on, or the environment sets ``JAXARM_XLA_FLAGS=0``.  A flag
    already given a value in XLA_FLAGS is left as the user set it.  The flags
    change only how XLA generates code, not the results (tested).
    """
    from jax._src import xla_bridge

    if os.environ.get("JAXARM_XLA_FLAGS", "1") == "0":
        return False
    if _jaxlib_minor() not in CPU_FLAGS_CHECKED_ON:
        import jaxlib
        import warnings

        checked = ", ".join(f"{a}.{b}.x" for a, b in CPU_FLAGS_CHECKED_ON)
        warnings.warn(f"jaxarm: jaxlib {getattr(jaxlib, '__version__', '?')} is not a version its XLA CPU flags "
                      f"were checked on ({checked}), so they are not set: CPU rollouts are correct but several "
                      "times slower (9x on experiments.bench without them). Install a checked jax, or set "
                      "JAXARM_XLA_FLAGS=0 to run without the flags and without this warning.", stacklevel=2)
        return False
    if xla_bridge.backends_are_initialized():
        return False
    flags = os.environ.get("XLA_FLAGS", "")
    for flag in CPU_FLAGS:
        if flag.split("=")[0] not in flags:
            flags = f"{flags} {flag}".strip()
    os.environ["XLA_FLAGS"] = flags
    return True


def use_host_cores(n: Optional[int] = None) -> bool:
    """Expose ``n`` (default: all cores) CPU devices; False if JAX is already initialised.

    A batch sharded over them runs one single-threaded loop nest per core
    (XLA's own splitting of each loop over threads pays a synchronisation per
    loop, and a rollout step is a dozen short loops).  (The code-generation
    flags were already set when this module was imported.)  Leaves an explicit
    user setting alone: a device
    count in XLA_FLAGS (``--xla_force_host_platform_device_count``) or in
    jax_num_cpu_devices.
    """
    from jax._src import xla_bridge

    if n is not None and (int(n) != n or n < 1):
        raise ValueError(f"n must be an integer >= 1 (got {n})")
    if xla_bridge.backends_are_initialized():
        return False
    n = int(n or os.cpu_count() or 1)
    if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        try:
            if jax.config.jax_num_cpu_devices in (-1, None):  # -1: not set (JAX_NUM_CPU_DEVICES neither)
                jax.config.update("jax_num_cpu_devices", n)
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


# Importing jaxarm (any module that compiles a rollout imports this one) sets
# the flags before anything is compiled.
set_cpu_flags()
