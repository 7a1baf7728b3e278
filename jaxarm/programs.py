"""Programs kept across runs: a warm run neither traces nor lowers what an earlier run did.

JAX's persistent compilation cache (:mod:`jaxarm.cache`) keeps XLA's output only; every process
still traces and lowers each program before the cache can answer, and for an n-joint arm that is
most of a warm run (the six-link dynamics inside RK4 and its tangents make programs of tens of
thousands of equations).  :func:`persistent` wraps a function like ``jax.jit`` and, while the
cache is on, keeps each program it lowers as ``jax.export``'s serialised StableHLO in
``<cache folder>/programs``.  A later call, in this process or another, with the same key loads
the file and calls it: one primitive to trace, and XLA's compilation answered by the cache below.

The key is exact: the function's module and name; every static argument and the structure of the
traced ones (their pytree nodes with their static fields, and each leaf's shape, dtype and weak
type), read by :func:`fingerprint`, which refuses a value it cannot read exactly; jaxarm's version
and a digest of its source files (so an edited checkout never loads an older program); the
versions of jax and jaxlib; the backend; and the configuration that shapes a lowering
(``jax_enable_x64``, the default matmul precision).  A different static structure lowers a new
program; values that are traced arguments (gains, parameters, logs) do not.

A call under a transformation (inside ``jit``, ``vmap``, ``grad``) and a call while the cache is off
are passed to the jitted function unchanged.  A file that cannot be read is set aside with a
warning and the program lowered again; one that cannot be written only costs the next run a trace.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import inspect
import os
import tempfile
import warnings
from pathlib import Path
from typing import Callable, Optional

import jax
import numpy as np

SUFFIX = ".jaxexport"
_HERE = Path(__file__).resolve().parent


@functools.lru_cache(maxsize=None)
def source_digest() -> str:
    """A digest of every Python source file of the jaxarm package (names and contents)."""
    h = hashlib.sha256()
    for path in sorted(_HERE.rglob("*.py")):
        h.update(str(path.relative_to(_HERE)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("jaxarm")
    except Exception:  # not installed: the source digest still tells checkouts apart
        return "unknown"


def fingerprint(value) -> str:
    """An exact text of a static value: equal texts for equal values, of the same types.

    Reads None, bool, int, float (by its hex form), complex, str, bytes, tuples, lists, dicts, named
    tuples, dataclasses, enums, numpy arrays and scalars (dtype, shape and bytes), numpy dtypes,
    and functions (module and name); raises TypeError on anything else.
    """
    t = type(value)
    name = f"{t.__module__}.{t.__qualname__}"
    if value is None or isinstance(value, (bool, int, str, bytes)):
        return f"{name}:{value!r}"
    if isinstance(value, float):
        return f"{name}:{value.hex()}"
    if isinstance(value, complex):
        return f"{name}:{value.real.hex()},{value.imag.hex()}"
    if isinstance(value, (np.ndarray, np.generic, jax.Array)):
        a = np.ascontiguousarray(np.asarray(value))
        return f"{name}:{a.dtype.str}{a.shape}:{hashlib.sha256(a.tobytes()).hexdigest()}"
    if isinstance(value, np.dtype):
        return f"{name}:{value.str}"
    if isinstance(value, tuple) and hasattr(value, "_fields"):  # a named tuple
        return f"{name}({','.join(f'{k}={fingerprint(v)}' for k, v in zip(value._fields, value))})"
    if isinstance(value, (tuple, list)):
        return f"{name}[{','.join(fingerprint(v) for v in value)}]"
    if isinstance(value, dict):
        items = sorted((fingerprint(k), fingerprint(v)) for k, v in value.items())
        return f"{name}{{{','.join(f'{k}:{v}' for k, v in items)}}}"
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return f"{name}({','.join(f'{f.name}={fingerprint(getattr(value, f.name))}' for f in dataclasses.fields(value))})"
    if isinstance(value, __import__("enum").Enum):
        return f"{name}.{value.name}"
    if inspect.isfunction(value) or inspect.isbuiltin(value):
        return f"function:{value.__module__}.{value.__qualname__}"
    raise TypeError(f"jaxarm.programs: no exact fingerprint for a static value of type {name}")


def _tree_text(treedef) -> str:
    """The pytree structure with each node's type and static fields, read exactly."""
    if treedef.num_nodes == 1 and treedef.num_leaves == 1:
        return "*"
    data = treedef.node_data()
    if data is None:  # None: an empty node
        return "None"
    kind, aux = data
    return (f"{kind.__module__}.{kind.__qualname__}<{fingerprint(aux)}>"
            f"({','.join(_tree_text(c) for c in treedef.children())})")


def _leaf_text(leaf) -> str:
    aval = jax.typeof(leaf)
    return f"{aval.dtype}{tuple(aval.shape)}{'w' if getattr(aval, 'weak_type', False) else ''}"


@functools.lru_cache(maxsize=None)
def available() -> bool:
    """Whether jax.export can serialise here (it needs the ``flatbuffers`` package, the ``cache`` extra:
    ``pip install jaxarm[cache]``; without it programs are traced in every run, as by ``jax.jit``)."""
    try:
        import flatbuffers  # noqa: F401  (jax.export's serialisation reads and writes with it)
    except ImportError:
        return False
    return True


def folder() -> Optional[Path]:
    """Where programs are kept: ``programs`` in the persistent compilation cache's folder; None while that
    cache is off or where programs cannot be serialised (:func:`available`)."""
    base = jax.config.jax_compilation_cache_dir
    return Path(base) / "programs" if base and available() else None


class Counter:
    """How many programs :func:`persistent` functions lowered and kept (``lowered``) and loaded from files
    (``loaded``) in this process."""

    lowered = 0
    loaded = 0

    @classmethod
    def counts(cls) -> dict:
        return {"lowered": cls.lowered, "loaded": cls.loaded}


def _read(path: Path):
    try:
        return jax.export.deserialize(bytearray(path.read_bytes()))
    except FileNotFoundError:
        return None
    except Exception as exc:  # a damaged or foreign file: set aside, lowered again
        warnings.warn(f"jaxarm: ignoring the unreadable program {path} ({type(exc).__name__}: {exc})", stacklevel=3)
        try:
            os.replace(path, path.with_suffix(".bad"))
        except OSError:
            pass
        return None


def _write(path: Path, blob: bytes) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".part-", suffix=SUFFIX)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(blob)
            os.replace(tmp, path)  # whole or not at all: a reader never meets half a program
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError as exc:
        warnings.warn(f"jaxarm: could not keep the program {path} ({exc})", stacklevel=3)


def persistent(fn: Optional[Callable] = None, *, static_argnames: tuple = ()):
    """``jax.jit(fn, static_argnames=...)`` whose programs outlive the process (module docstring).

    Static arguments must be passed by keyword.  ``wrapped.jitted`` is the plain jitted function.  A function
    outside the jaxarm package is keyed by its own file's digest besides, not by the files it calls into.
    """
    if fn is None:
        return functools.partial(persistent, static_argnames=static_argnames)
    static = tuple(static_argnames)
    jitted = jax.jit(fn, static_argnames=static)
    label = f"{fn.__module__}.{fn.__qualname__}"
    source = inspect.getsourcefile(fn)
    if source and not Path(source).resolve().is_relative_to(_HERE):  # outside jaxarm: its own file's digest too
        label += ":" + hashlib.sha256(Path(source).read_bytes()).hexdigest()
    memo: dict = {}

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        where = folder()
        fixed = {k: kwargs.pop(k) for k in static if k in kwargs}
        leaves, tree = jax.tree.flatten((args, kwargs))
        if where is None or any(isinstance(x, jax.core.Tracer) for x in leaves):
            return jitted(*args, **kwargs, **fixed)
        try:
            key = "\n".join([label, _version(), source_digest(), jax.__version__, jax.lib.__version__,
                             jax.default_backend(), str(jax.config.jax_enable_x64),
                             str(jax.config.jax_default_matmul_precision), _tree_text(tree),
                             ";".join(_leaf_text(x) for x in leaves), fingerprint(sorted(fixed.items()))])
        except TypeError:  # a static value without an exact fingerprint: this call is not kept
            return jitted(*args, **kwargs, **fixed)
        digest = hashlib.sha256(key.encode()).hexdigest()[:32]
        call = memo.get(digest)
        if call is None:
            path = where / f"{fn.__name__}-{digest}{SUFFIX}"
            exported = _read(path)
            if exported is None:
                exported = jax.export.export(jitted)(*args, **kwargs, **fixed)
                _write(path, exported.serialize())
                Counter.lowered += 1
            else:
                Counter.loaded += 1
            call = memo[digest] = jax.jit(exported.call)
        return call(*args, **kwargs)

    wrapped.jitted = jitted
    return wrapped
