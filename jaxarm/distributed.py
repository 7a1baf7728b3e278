"""Several processes, on one host or many, as one batch: JAX's multi-controller runtime.

Every process runs the same program on the same inputs (SPMD).
:func:`initialize` joins the processes (``jax.distributed.initialize``), after
which ``jax.devices()`` lists the devices of all of them;
:func:`jaxarm.evaluate_batch` then splits its batch over all those devices,
each process computes the rollouts of its own devices, and the summaries
are gathered once, so every process returns the whole batch's results,
equal to what one process computes alone.

Where the processes come from:

* the environment variables ``JAX_COORDINATOR_ADDRESS`` (host:port of
  process 0), ``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID``, as the
  launcher below sets them;
* with ``cluster=True`` (the experiments' and the tuner's ``--distributed``),
  a cluster job JAX knows (SLURM's ``srun``, Open MPI's ``mpirun``, and the
  others ``jax.distributed`` detects), where JAX finds all three on its own;
* ``python -m jaxarm.distributed --processes N -- COMMAND ...`` starts N
  local processes of COMMAND on the loopback interface, the host's cores
  shared among them (for trying a multi-process run on one machine, and for
  the tests).
"""

from __future__ import annotations

import argparse
import os
import re
import socket
import subprocess
import sys
import tempfile
from typing import Optional

import jax
import numpy as np

ENV = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")


def _int_env(name: str) -> Optional[int]:
    v = os.environ.get(name)
    if v is None or v == "":
        return None
    try:
        return int(v)
    except ValueError:
        raise ValueError(f"{name} must be an integer (got {v!r})") from None


def _check(coordinator_address, num_processes, process_id):
    if coordinator_address is not None and not re.fullmatch(r"\[?[^\s\]]+\]?:\d{1,5}", str(coordinator_address)):
        raise ValueError(f"coordinator_address must be host:port (got {coordinator_address!r})")
    if num_processes is not None and (isinstance(num_processes, bool) or int(num_processes) != num_processes
                                      or num_processes < 1):
        raise ValueError(f"num_processes must be an integer >= 1 (got {num_processes!r})")
    if process_id is not None:
        if num_processes is None:
            raise ValueError("process_id needs num_processes")
        if isinstance(process_id, bool) or int(process_id) != process_id or not 0 <= process_id < num_processes:
            raise ValueError(f"process_id must be an integer in [0, {num_processes - 1}] (got {process_id!r})")


def initialize(coordinator_address: Optional[str] = None, num_processes: Optional[int] = None,
               process_id: Optional[int] = None, cluster: bool = False) -> bool:
    """Join this process to the others of its job; True if it now runs as one of several.

    Arguments left ``None`` come from ``JAX_COORDINATOR_ADDRESS``,
    ``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID``.  With none of them set,
    ``cluster=True`` lets JAX find all three in a cluster job it knows (SLURM,
    Open MPI, ...), and otherwise this stays a single process (False, nothing
    done).  Must run before JAX first computes anything (it raises
    RuntimeError otherwise).  Calling it again after it succeeded is a no-op.
    """
    from jax._src import distributed as _dist
    from jax._src import xla_bridge

    if _dist.global_state.client is not None:  # already joined
        return jax.process_count() > 1
    coordinator_address = coordinator_address or os.environ.get(ENV[0]) or None
    num_processes = _int_env(ENV[1]) if num_processes is None else num_processes
    process_id = _int_env(ENV[2]) if process_id is None else process_id
    _check(coordinator_address, num_processes, process_id)
    explicit = coordinator_address is not None or num_processes is not None
    if not explicit and not cluster:
        return False
    if explicit and num_processes == 1:
        return False
    if explicit and (coordinator_address is None or num_processes is None or process_id is None):
        missing = [k for k, v in zip(ENV, (coordinator_address, num_processes, process_id)) if v is None]
        raise ValueError(f"a multi-process run needs the coordinator address, the process count and this "
                         f"process's id; missing: {', '.join(missing)}")
    if xla_bridge.backends_are_initialized():
        raise RuntimeError("jaxarm.distributed.initialize must run before JAX first computes anything "
                           "(call it at the top of the program, before any array is made)")
    if explicit:
        jax.distributed.initialize(coordinator_address, int(num_processes), int(process_id))
    else:
        try:
            jax.distributed.initialize()
        except (ValueError, RuntimeError) as exc:
            raise RuntimeError(f"no cluster job found to join ({exc}); set {', '.join(ENV)} or launch with "
                               "python -m jaxarm.distributed") from None
    return jax.process_count() > 1


def is_writer() -> bool:
    """True on the process that writes the results (process 0, or the only one)."""
    return jax.process_index() == 0


def is_multiprocess() -> bool:
    """True when this process is one of several (after :func:`initialize`)."""
    from jax._src import distributed as _dist

    return _dist.global_state.client is not None and jax.process_count() > 1


def global_array(x, sharding):
    """The host array ``x`` (the same on every process) as a global jax.Array with ``sharding``:
    each process puts only the pieces of its own devices."""
    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])


def to_host(tree):
    """Every leaf as a numpy array on this process: gathered from all processes where a leaf
    is spread over devices of several (one collective for the whole tree)."""
    leaves, treedef = jax.tree.flatten(tree)
    spread = [i for i, a in enumerate(leaves) if isinstance(a, jax.Array) and not a.is_fully_addressable]
    if spread:
        from jax.experimental import multihost_utils

        gathered = multihost_utils.process_allgather([leaves[i] for i in spread], tiled=True)
        for i, a in zip(spread, gathered):
            leaves[i] = a
    return treedef.unflatten([np.asarray(a) for a in leaves])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch(command: list, processes: int, cores: Optional[int] = None, timeout: Optional[float] = None) -> int:
    """Run ``command`` as ``processes`` local processes joined on the loopback interface.

    Each gets the environment :func:`initialize` reads and an equal share of
    the host's ``cores`` (default all) as CPU devices.  Process 0's output
    passes through; the others' goes to stderr only if they fail.  Returns the
    first non-zero exit code, or 0.
    """
    if isinstance(processes, bool) or int(processes) != processes or processes < 1:
        raise ValueError(f"processes must be an integer >= 1 (got {processes!r})")
    if not command:
        raise ValueError("command must name the program to run")
    cores = int(cores or os.cpu_count() or 1)
    per = max(1, cores // processes)
    address = f"127.0.0.1:{_free_port()}"
    procs, logs = [], []
    for i in range(processes):
        env = dict(os.environ, JAX_COORDINATOR_ADDRESS=address, JAX_NUM_PROCESSES=str(processes),
                   JAX_PROCESS_ID=str(i), JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
        flags = re.sub(r"--xla_force_host_platform_device_count=\S+", "", env.get("XLA_FLAGS", ""))
        env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={per}".strip()
        log = None if i == 0 else tempfile.TemporaryFile()  # a file, not a pipe: no process blocks on output
        logs.append(log)
        procs.append(subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT if log else None))
    codes = []
    try:
        for i, (p, log) in enumerate(zip(procs, logs)):
            p.wait(timeout=timeout)
            codes.append(p.returncode)
            if p.returncode and log is not None:
                log.seek(0)
                sys.stderr.write(f"[process {i}, exit {p.returncode}]\n" + log.read().decode(errors="replace"))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        for log in logs:
            if log is not None:
                log.close()
    return next((c for c in codes if c), 0)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxarm.distributed",
                                description="Run a command as several local processes of one JAX job "
                                            "(loopback coordinator), the host's cores shared among them.")
    p.add_argument("--processes", type=int, default=2, help="number of processes (default 2)")
    p.add_argument("--cores", type=int, default=None, help="cores to share among them (default: all)")
    p.add_argument("command", nargs=argparse.REMAINDER, help="-- then the command, e.g. -- python -m experiments.gain_grids")
    args = p.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if args.processes < 1:
        p.error(f"--processes must be >= 1 (got {args.processes})")
    if args.cores is not None and args.cores < 1:
        p.error(f"--cores must be >= 1 (got {args.cores})")
    if not command:
        p.error("give the command to run after --")
    return launch(command, args.processes, args.cores)


if __name__ == "__main__":
    raise SystemExit(main())
