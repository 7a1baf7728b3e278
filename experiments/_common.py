"""Shared plumbing of the experiment scripts: output folder, JSON, figure saving, CLI errors."""

from __future__ import annotations

import argparse
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from tuning import io  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "output")


class Parser(argparse.ArgumentParser):
    def error(self, message):
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        sys.exit(2)

    def parse_args(self, args=None, namespace=None):
        """Parse, then join the other processes of a multi-process job (``--distributed``, or the
        JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID that ``python -m
        jaxarm.distributed`` sets) before anything is computed."""
        ns = super().parse_args(args, namespace)
        from jaxarm import distributed

        try:
            distributed.initialize(cluster=getattr(ns, "distributed", False))
        except (ValueError, RuntimeError) as exc:
            self.error(str(exc))
        return ns


def parser(name: str, doc: str) -> Parser:
    from jaxarm.parallel import use_host_cores

    use_host_cores()  # before JAX starts: one CPU device per core, batches are split over them
    from jaxarm import cache

    cache.enable()  # JAX's persistent compilation cache (JAXARM_CACHE=0: off)
    p = Parser(prog=f"python -m experiments.{name}", description=doc,
               formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--out", default=os.path.join(ROOT, name), help="output folder")
    p.add_argument("--quick", action="store_true", help="a small, fast version (for tests)")
    p.add_argument("--distributed", action="store_true",
                   help="join the processes of a cluster job JAX detects (srun, mpirun); batches are split over "
                        "all of them and process 0 writes the results (python -m jaxarm.distributed starts "
                        "local ones without this flag)")
    return p


def _writer() -> bool:
    from jaxarm.distributed import is_writer

    return is_writer()


def save_figure(fig, folder: str, name: str) -> str:
    """Write ``fig`` to folder/name (on the writing process only) and close it."""
    path = os.path.join(folder, name)
    try:
        if _writer():
            io.write_figure(fig, path)
    finally:
        plt.close(fig)
    return path


def save_json(folder: str, name: str, obj) -> str:
    path = os.path.join(folder, name)
    if _writer():
        io.write_json(path, obj)
    return path


def save_text(folder: str, name: str, text: str) -> str:
    path = os.path.join(folder, name)
    if _writer():
        io.write_text(path, text)
    return path


def report(folder: str, name: str, lines) -> int:
    """Write the table ``lines`` to folder/name, print it (on the writing process), and return exit code 0."""
    text = "\n".join(lines) + "\n"
    save_text(folder, name, text)
    if _writer():
        print(text)
    return 0
