"""``evaluate_batch``: the rollout vmapped over a batch of law parameters, chunked, split over devices."""

from __future__ import annotations

import functools
from typing import Optional, Sequence

import jax
import jax.numpy as jnp

from jaxarm._pytree import check_number
from jaxarm.distributed import global_array, to_host
from jaxarm.parallel import batch_sharding
from jaxarm.rollout import run
from jaxarm.simulation import Simulation, validated
from jaxarm.summary import Summary


MIN_PER_DEVICE = 64


def evaluate_batch(
    sim: Simulation, gains, chunk_size: Optional[int] = None, devices: Optional[Sequence] = None,
    fields: Optional[Sequence[str]] = None,
) -> Summary:
    """``vmap`` of :func:`evaluate` over the leading axis of every gain leaf.

    ``fields`` (names of :class:`Summary` fields, e.g. ``("ise",)``): compute only
    those statistics; the others come back as ``None``.  Called eagerly, the
    compiled program is then the rollout and the statistics asked for, nothing
    else (inside the caller's ``jit`` XLA drops unread statistics by itself).

    The batch is split over ``devices`` with ``jax.sharding`` (default: as
    many of ``jax.devices()`` as give each at least ``MIN_PER_DEVICE``
    rollouts); called inside the caller's ``jit``/``grad``/``jvp``, by a
    sharding constraint on the batch axis, so the compiled program splits it
    the same way.  With ``chunk_size``, each device runs its
    share in chunks of that many rollouts (``lax.map``), so memory stays
    bounded for any batch size.  The result is the same as a plain ``vmap``.

    After :func:`jaxarm.distributed.initialize` joined several processes, a
    call outside ``jit`` splits the batch over the devices of all of them:
    every process must make the same call with the same gains (SPMD), each
    computes its own devices' share, and the summaries are gathered once, so
    every process returns the whole batch, equal to one process's result.
    """
    fields = _check_fields(fields)
    gains = batch_gains(validated(sim, gains, check=False))
    validated(sim, jax.tree.map(lambda a: a[0], gains))
    if chunk_size is not None and (int(chunk_size) != chunk_size or chunk_size < 1):
        raise ValueError(f"chunk_size must be an integer >= 1 (got {chunk_size})")
    first = jax.tree.leaves(gains)[0]
    batch = int(first.shape[0])
    traced = isinstance(first, jax.core.Tracer)  # inside the caller's jit/grad/vmap
    if devices is None:
        # Splitting pays only when each device gets a real batch; below that the
        # per-step synchronisation costs more than the second core gives.  Several
        # processes (jaxarm.distributed) each give the same number of their devices;
        # inside the caller's jit each process computes on its own.
        nproc = 1 if traced else jax.process_count()
        per = max(1, min(jax.local_device_count(), batch // (MIN_PER_DEVICE * nproc)))
        devices = jax.local_devices()[:per] if nproc == 1 else [d for ds in _by_process() for d in ds[:per]]
    devices = list(devices)
    if not devices:
        raise ValueError("devices must name at least one device")
    spread = any(d.process_index != jax.process_index() for d in devices)
    if spread and traced:
        raise ValueError("devices: inside a traced function evaluate_batch uses this process's devices only "
                         "(call it outside jit to split the batch over several processes)")
    per_device = -(-batch // len(devices))
    chunk = per_device if chunk_size is None else min(int(chunk_size), per_device)
    steps = -(-per_device // chunk)
    padded = steps * chunk * len(devices)
    # (steps, devices * chunk), element [s, j] = rollout j * steps + s: the
    # second axis is split over the devices, and each device's columns are one
    # contiguous block of the batch, so a batch already sharded in blocks (as
    # under jit) lines up with it and every chunk keeps all devices busy.
    width = len(devices) * chunk
    pad = lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], padded - batch, axis=0)]).reshape(
        (width, steps) + a.shape[1:]).swapaxes(0, 1)
    gains = jax.tree.map(pad, gains)
    if len(devices) > 1 and traced:  # the caller compiles: ask the compiler to split the batch axis
        gains = jax.lax.with_sharding_constraint(gains, batch_sharding(width, devices, axis=1))
    elif spread:  # several processes: each puts, computes and holds the columns of its own devices
        sharding = batch_sharding(width, devices, axis=1)
        gains = jax.tree.map(lambda a: global_array(a, sharding), gains)
    elif len(devices) > 1:
        gains = jax.device_put(gains, batch_sharding(width, devices, axis=1))
    elif devices[0] != jax.devices()[0] and not traced:
        gains = jax.device_put(gains, devices[0])
    out = _evaluate_chunks(sim, gains, fields)
    if spread:  # gathered once, the whole batch on every process
        out = jax.tree.map(jnp.asarray, to_host(out))
    return jax.tree.map(lambda a: a.swapaxes(0, 1).reshape((padded,) + a.shape[2:])[:batch], out)


def _by_process() -> list:
    """The devices of every process, one list per process in process order."""
    out = {}
    for d in jax.devices():
        out.setdefault(d.process_index, []).append(d)
    return [out[k] for k in sorted(out)]


def batch_gains(gains):
    """Give every leaf of a parameter pytree the common leading batch axis (scalars are broadcast)."""
    leaves, treedef = jax.tree.flatten(gains)
    if not leaves:
        raise TypeError(f"gains must be a parameter pytree with numeric leaves (got {type(gains).__name__})")
    for path, leaf in jax.tree_util.tree_flatten_with_path(gains)[0]:
        check_number("gains" + jax.tree_util.keystr(path), leaf)
    leaves = [jnp.asarray(a) for a in leaves]
    sizes = sorted({a.shape[0] for a in leaves if a.ndim > 0})
    if len(sizes) != 1:
        raise ValueError(f"batched gains need one common leading batch size (got sizes {sizes})")
    (b,) = sizes
    if b == 0:
        raise ValueError("gains: the batch is empty (leading axis of length 0)")
    return treedef.unflatten([a if a.ndim > 0 else jnp.full((b,), a) for a in leaves])


def _check_fields(fields):
    if fields is None:
        return None
    if isinstance(fields, str):
        fields = (fields,)
    fields = tuple(fields)
    unknown = [f for f in fields if f not in Summary._fields]
    if unknown or not fields:
        raise ValueError(f"fields must name Summary fields, one or more of {', '.join(Summary._fields)} "
                         f"(got {list(fields) if fields else 'none'})")
    return tuple(f for f in Summary._fields if f in fields)  # one order: one compiled program per set


def _only(summary: Summary, fields):
    return summary if fields is None else Summary(**{f: getattr(summary, f) if f in fields else None
                                                     for f in Summary._fields})


@functools.partial(jax.jit, static_argnames="fields")
def _evaluate_chunks(sim, gains, fields=None):
    one = jax.vmap(lambda g: _only(run(sim, g, False), fields))
    if jax.tree.leaves(gains)[0].shape[0] == 1:  # a single chunk: no outer loop (it costs about 40 %)
        return jax.tree.map(lambda a: a[None], one(jax.tree.map(lambda a: a[0], gains)))
    return jax.lax.map(one, gains)
