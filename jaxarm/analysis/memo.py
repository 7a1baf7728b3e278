"""The host analyses' results kept by the content of their inputs.

A tuning run reports the same loop more than once: the margins of the nominal loop, then of each
scenario (a scenario that only adds noise or quantisation has the nominal linear loop), then the loop
picture, which draws the curves behind those same margins and responses.  :func:`memoised` keeps a
function's last results keyed by the exact text of its arguments' values, defaults included
(:func:`jaxarm.programs.fingerprint`, which also keys the programs kept across runs), so a repeat
costs a hash instead of the eigenvalues again.

The results are returned in fresh containers around read-only arrays: a caller cannot change what a
later caller gets.
"""

from __future__ import annotations

import collections
import functools
import inspect
import threading

import jax
import numpy as np

from jaxarm.programs import fingerprint


def key(bound: inspect.BoundArguments) -> str:
    """The exact text of a call's arguments, defaults included (:func:`jaxarm.programs.fingerprint`: every
    array by its dtype, shape and a digest of its bytes); a JAX array and a numpy array of the same values
    are one argument."""
    return fingerprint({k: np.asarray(v) if isinstance(v, jax.Array) else v for k, v in bound.arguments.items()})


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
    """Decorator: keep the last ``maxsize`` results of a function of host values, keyed by :func:`key`."""

    def wrap(fn):
        kept = collections.OrderedDict()
        lock = threading.Lock()
        signature = inspect.signature(fn)

        @functools.wraps(fn)
        def call(*args, **kwargs):
            bound = signature.bind(*args, **kwargs)
            bound.apply_defaults()  # f(a, k=1), f(a, 1) and f(a) are one call
            k = key(bound)
            with lock:
                if k in kept:
                    kept.move_to_end(k)
                    call.hits += 1
                    return _frozen(kept[k])
            out = _frozen(fn(*args, **kwargs))
            with lock:
                kept[k] = out
                while len(kept) > maxsize:
                    kept.popitem(last=False)
            return _frozen(out)

        call.hits = 0
        call.cache_clear = kept.clear
        return call

    return wrap
