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


def parser(name: str, doc: str) -> Parser:
    from jaxarm.parallel import use_host_cores

    use_host_cores()  # before JAX starts: one CPU device per core, batches are split over them
    p = Parser(prog=f"python -m experiments.{name}", description=doc,
               formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--out", default=os.path.join(ROOT, name), help="output folder")
    p.add_argument("--quick", action="store_true", help="a small, fast version (for tests)")
    return p


def save_figure(fig, folder: str, name: str) -> str:
    path = os.path.join(folder, name)
    try:
        io.write_figure(fig, path)
    finally:
        plt.close(fig)
    return path


def save_json(folder: str, name: str, obj) -> str:
    path = os.path.join(folder, name)
    io.write_json(path, obj)
    return path


def save_text(folder: str, name: str, text: str) -> str:
    path = os.path.join(folder, name)
    io.write_text(path, text)
    return path


def report(folder: str, name: str, lines) -> int:
    """Write the table ``lines`` to folder/name, print it, and return exit code 0."""
    text = "\n".join(lines) + "\n"
    save_text(folder, name, text)
    print(text)
    return 0
