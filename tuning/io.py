"""Atomic file writes: a killed run never leaves a half-written file."""

from __future__ import annotations

import json
import math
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


def strict(obj):
    """``obj`` with every non-finite float written as the string "inf", "-inf" or "nan" (strict JSON)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return "nan" if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, dict):
        return {k: strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict(v) for v in obj]
    return obj


def write_json(path: str, obj) -> None:
    """Strict JSON (RFC 8259): unbounded values such as an infinite limit are the string "inf"."""
    write_atomic(path, (json.dumps(strict(obj), indent=2, allow_nan=False) + "\n").encode())


def write_text(path: str, text: str) -> None:
    write_atomic(path, text.encode())


def write_pickle(path: str, obj) -> None:
    write_atomic(path, pickle.dumps(obj))


def read_pickle(path: str):
    with open(path, "rb") as f:
        return pickle.load(f)
