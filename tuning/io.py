"""Atomic file writes: a killed run never leaves a half-written file."""

from __future__ import annotations

import json
import os
import pickle
import tempfile


def write_atomic(path: str, data: bytes) -> None:
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=os.path.basename(path))
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path: str, obj) -> None:
    write_atomic(path, (json.dumps(obj, indent=2, allow_nan=True) + "\n").encode())


def write_text(path: str, text: str) -> None:
    write_atomic(path, text.encode())


def write_pickle(path: str, obj) -> None:
    write_atomic(path, pickle.dumps(obj))


def read_pickle(path: str):
    with open(path, "rb") as f:
        return pickle.load(f)
