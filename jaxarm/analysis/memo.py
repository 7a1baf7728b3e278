"""The host analyses' results kept by the content of their inputs.

A tuning run reports the same loop more than once: the margins of the nominal loop, then of each
scenario (a scenario that only adds noise or quantisation has the nominal linear loop), then the loop
picture, which draws the curves behind those same margins and responses.  :func:`memoised` keeps a
function's last results keyed by a digest of its arguments' values, defaults included (every array's dtype,
shape and bytes; every other argument's ``repr``), so a repeat costs a hash instead of the eigenvalues again.

The results are returned in fresh containers around read-only arrays: a caller cannot change what a
later caller gets.
"""

from __future__ import annotations

import collections
import functools
import hashlib
import inspect
import threading

import numpy as np


def _feed(h, x) -> None:
    if isinstance(x, (list, tuple)):
        h.update(f"{type(x).__name__}{len(x)}(".encode())
        for v in x:
            _feed(h, v)
        h.update(b")")
    elif isinstance(x, dict):
        h.update(f"dict{len(x)}(".encode())
        for k in sorted(x):
            h.update(repr(k).encode())
            _feed(h, x[k])
        h.update(b")")
    elif hasattr(x, "shape") and hasattr(x, "dtype"):  # numpy and JAX arrays, numpy scalars
        a = np.ascontiguousarray(np.asarray(x))
        h.update(f"array{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    else:
        h.update(f"{type(x).__name__}:{x!r}".encode())


def digest(args, kwargs) -> bytes:
    """A digest of the values of ``args`` and ``kwargs``."""
    h = hashlib.blake2b(digest_size=20)
    _feed(h, args)
    _feed(h, kwargs)
    return h.digest()


def _frozen(x):
    """``x`` in fresh containers, its arrays read-only views."""
    if isinstance(x, np.ndarray):
        v = x.view()
        v.flags.writeable = False
        return v
    if isinstance(x, dict):
        return {k: _frozen(v) for k, v in x.items()}
    if isinstance(x, tuple):
        return tuple(_frozen(v) for v in x)
    if isinstance(x, list):
        return [_frozen(v) for v in x]
    return x


def memoised(maxsize: int):
    """Decorator: keep the last ``maxsize`` results of a function of host values, keyed by :func:`digest`."""

    def wrap(fn):
        kept = collections.OrderedDict()
        lock = threading.Lock()
        signature = inspect.signature(fn)

        @functools.wraps(fn)
        def call(*args, **kwargs):
            bound = signature.bind(*args, **kwargs)
            bound.apply_defaults()  # f(a, k=1), f(a, 1) and f(a) are one call
            key = digest((), bound.arguments)
            with lock:
                if key in kept:
                    kept.move_to_end(key)
                    call.hits += 1
                    return _frozen(kept[key])
            out = _frozen(fn(*args, **kwargs))
            with lock:
                kept[key] = out
                while len(kept) > maxsize:
                    kept.popitem(last=False)
            return _frozen(out)

        call.hits = 0
        call.cache_clear = kept.clear
        return call

    return wrap
