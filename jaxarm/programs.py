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
type, and a sharding over several devices), read by :func:`fingerprint`, which refuses a value it
cannot read exactly; jaxarm's version and a digest of the source files of jaxarm and the tuner (so
an edited checkout never loads an older program); the versions of jax and jaxlib; the backend and
its device count; and the configuration that shapes a lowering (``jax_enable_x64``, the default
matmul precision).  A closure (:func:`kept`: the tuner's judge and optimiser step) is keyed by its
code and every value it closes over, read the same way.  A different static structure lowers a new
program; values that are traced arguments (gains, parameters, logs) do not.

A call under a transformation (inside ``jit``, ``vmap``, ``grad``), a call while the cache is off, and
a call in a job of several processes (``jaxarm.distributed``) are passed to the jitted function
unchanged.  A file that cannot be read is set aside with a
warning and the program lowered again; one that cannot be written only costs the next run a trace.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import inspect
import json
import os
import tempfile
import warnings
from pathlib import Path
from typing import Callable, Optional

import jax
import numpy as np

SUFFIX = ".jaxexport"
_HERE = Path(__file__).resolve().parent


PACKAGES = (_HERE, _HERE.parent / "tuning")  # jaxarm, and the tuner beside it, whose closures are kept too


@functools.lru_cache(maxsize=None)
def source_digest() -> str:
    """A digest of every Python source file of the jaxarm and tuning packages (names and contents)."""
    h = hashlib.sha256()
    for root in PACKAGES:
        for path in sorted(root.rglob("*.py")):
            h.update(str(path.relative_to(root.parent)).encode())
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
    tuples, dataclasses, enums, numpy and JAX arrays and scalars (dtype, shape and bytes), numpy dtypes,
    types, and functions (module, name, line, a digest of their code, their defaults and the values they
    close over; for a function outside jaxarm and the tuner also the module-level values its code names);
    partials by their parts; raises TypeError on anything else.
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
    if isinstance(value, functools.partial):
        return f"{name}({fingerprint(value.func)},{fingerprint(value.args)},{fingerprint(value.keywords)})"
    if inspect.isfunction(value):  # its code, where it is, its defaults and what it closes over
        head = f"function:{value.__module__}.{value.__qualname__}@{value.__code__.co_firstlineno}"
        if id(value) in _VISITING:  # a function met again inside itself (recursion): named, not read again
            return head
        _VISITING.add(id(value))
        try:
            code = value.__code__
            cells = tuple(c.cell_contents for c in value.__closure__ or ())
            # outside jaxarm and the tuner (whose files the source digest reads) also the globals it names
            outside = "" if _inside(value) else fingerprint(_globals_named(value))
            return (f"{head}:{_code_text(code)}({fingerprint(value.__defaults__)},"
                    f"{fingerprint(value.__kwdefaults__)},{fingerprint(cells)}){outside}")
        finally:
            _VISITING.discard(id(value))
    if inspect.isbuiltin(value) or isinstance(value, (np.ufunc, type)):
        return f"{name}:{getattr(value, '__module__', '')}.{getattr(value, '__qualname__', value.__name__)}"
    raise TypeError(f"jaxarm.programs: no exact fingerprint for a static value of type {name}")


_VISITING: set = set()  # the functions fingerprint() is reading now (a recursion names them only)


def _inside(fn) -> bool:
    """Whether ``fn`` is defined in jaxarm or the tuner, whose every source file the key's digest reads."""
    source = inspect.getsourcefile(fn) if inspect.isfunction(fn) else None
    return bool(source) and any(Path(source).resolve().is_relative_to(r) for r in PACKAGES)


def _globals_named(fn) -> dict:
    """The module-level values ``fn``'s code (and the code nested in it) names, modules by their names."""
    names, todo = set(), [fn.__code__]
    while todo:
        code = todo.pop()
        names.update(code.co_names)
        todo.extend(c for c in code.co_consts if inspect.iscode(c))
    out = {}
    for k in sorted(names):
        if k in fn.__globals__:
            v = fn.__globals__[k]
            out[k] = f"module:{v.__name__}" if inspect.ismodule(v) else v
    return out


def _code_text(code) -> str:
    """A digest of a code object: its bytecode, names and constants (nested code objects read the same way)."""
    consts = [_code_text(c) if inspect.iscode(c) else repr(c) for c in code.co_consts]
    text = "|".join([code.co_code.hex(), repr(code.co_names), repr(code.co_varnames), repr(code.co_freevars),
                     *consts])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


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
    sharding = f"@{leaf.sharding}" if isinstance(leaf, jax.Array) and len(leaf.sharding.device_set) > 1 else ""
    return f"{aval.dtype}{tuple(aval.shape)}{'w' if getattr(aval, 'weak_type', False) else ''}{sharding}"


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

    @classmethod
    def since(cls, before: dict) -> dict:
        """The counts since ``before`` (an earlier :meth:`counts`): one run's, in a process that runs several."""
        return {k: v - before[k] for k, v in cls.counts().items()}


MAGIC = b"jaxarm-program 1\n"


def _type_name(kind) -> str:
    return f"{kind.__module__}:{kind.__qualname__}"


def _node_types(treedef, into: set) -> set:
    """The node types of a pytree structure that are neither JAX's own containers nor None."""
    if treedef.num_nodes == 1 and treedef.num_leaves == 1:
        return into
    data = treedef.node_data()
    if data is not None and data[0] not in (tuple, list, dict, type(None)):
        into.add(data[0])
    for c in treedef.children():
        _node_types(c, into)
    return into


def _serializable(kind) -> None:
    """Register a named tuple for jax.export's calling convention (a pytree_dataclass registers itself)."""
    from jax._src.export import _export

    if kind in _export.serialization_registry:
        return
    if issubclass(kind, tuple) and hasattr(kind, "_fields"):
        jax.export.register_namedtuple_serialization(kind, serialized_name=_type_name(kind))
    else:
        raise TypeError(f"jaxarm.programs: the pytree node {_type_name(kind)} cannot be serialised")


def _import_type(name: str):
    import importlib

    module, qualname = name.split(":")
    obj = importlib.import_module(module)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    return obj


def _pack(exported) -> bytes:
    kinds = _node_types(exported.in_tree, set()) | _node_types(exported.out_tree, set())
    for k in kinds:
        _serializable(k)
    header = json.dumps(sorted(_type_name(k) for k in kinds)).encode()
    return MAGIC + header + b"\n" + bytes(exported.serialize())


def _read(path: Path):
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    try:
        if not data.startswith(MAGIC):
            raise ValueError("not a jaxarm program")
        header, blob = data[len(MAGIC):].split(b"\n", 1)
        for name in json.loads(header):  # the node types its calling convention names, registered before reading
            _serializable(_import_type(name))
        return jax.export.deserialize(bytearray(blob))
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


class _Kept:
    """A jitted function whose programs are kept in :func:`folder` under a key (the module docstring)."""

    def __init__(self, jitted, label: str, name: str, static: tuple):
        self.jitted, self.label, self.name, self.static = jitted, label, name, static
        self.memo: dict = {}

    def key_text(self, tree, leaves, fixed) -> str:
        """The text whose digest names the program for these arguments (the module docstring)."""
        return "\n".join([self.label, _version(), source_digest(), jax.__version__, jax.lib.__version__,
                          jax.default_backend(), str(jax.device_count()), str(jax.config.jax_enable_x64),
                          str(jax.config.jax_default_matmul_precision), _tree_text(tree),
                          ";".join(_leaf_text(x) for x in leaves), fingerprint(sorted(fixed.items()))])

    def _call_for(self, args, kwargs):
        """The callable for these arguments (a kept program's, else the jitted function) and the keyword
        arguments it takes."""
        where = folder()
        fixed = {k: kwargs.pop(k) for k in self.static if k in kwargs}
        leaves, tree = jax.tree.flatten((args, kwargs))
        plain = functools.partial(self.jitted, **fixed)
        if where is None or jax.process_count() > 1 or any(isinstance(x, jax.core.Tracer) for x in leaves):
            return plain  # (several processes: each would lower its own part of a global program)
        try:
            key = self.key_text(tree, leaves, fixed)
        except TypeError:  # a static value without an exact fingerprint: this call is not kept
            return plain
        digest = hashlib.sha256(key.encode()).hexdigest()[:32]
        call = self.memo.get(digest)
        if call is None:
            path = where / f"{self.name}-{digest}{SUFFIX}"
            exported = _read(path)
            if exported is None:
                try:
                    exported = jax.export.export(self.jitted)(*args, **kwargs, **fixed)
                    blob = _pack(exported)
                except (TypeError, ValueError, NotImplementedError) as exc:
                    # what jax.export cannot carry (a calling convention, a custom call it does not guarantee
                    # stable): traced in every run, as by jax.jit
                    warnings.warn(f"jaxarm: {self.name}: not kept ({exc})", stacklevel=3)
                    call = self.memo[digest] = plain
                    return call
                _write(path, blob)
                Counter.lowered += 1
            else:
                Counter.loaded += 1
            call = self.memo[digest] = jax.jit(exported.call)
        return call

    def __call__(self, *args, **kwargs):
        return self._call_for(args, kwargs)(*args, **kwargs)

    def lower(self, *args, **kwargs):
        """As ``jax.jit(fn).lower``: ``.compile()`` on the result gives the program for these arguments."""
        call = self._call_for(args, kwargs)
        if isinstance(call, functools.partial):  # the plain jit, its static arguments bound
            return call.func.lower(*args, **kwargs, **call.keywords)
        return call.lower(*args, **kwargs)


def persistent(fn: Optional[Callable] = None, *, static_argnames: tuple = ()):
    """``jax.jit(fn, static_argnames=...)`` whose programs outlive the process (module docstring).

    Static arguments must be passed by keyword.  ``.jitted`` is the plain jitted function, ``.lower`` lowers as
    ``jax.jit``'s does.  A function outside the jaxarm and tuning packages is keyed by its own file's digest
    besides, not by the files it calls into.
    """
    if fn is None:
        return functools.partial(persistent, static_argnames=static_argnames)
    label = f"{fn.__module__}.{fn.__qualname__}"
    source = inspect.getsourcefile(fn)
    if source and not _inside(fn):  # its own file's digest too
        label += ":" + hashlib.sha256(Path(source).read_bytes()).hexdigest()
    kept_fn = _Kept(jax.jit(fn, static_argnames=tuple(static_argnames)), label, fn.__name__, tuple(static_argnames))
    kept_fn.__doc__, kept_fn.__wrapped__ = fn.__doc__, fn
    return kept_fn


def kept(fn: Callable, key, name: str):
    """``jax.jit(fn)`` for a closure, its programs kept under ``name`` and ``key``: a value whose
    :func:`fingerprint` determines everything ``fn`` closes over (a tuning problem and its options), read with
    jaxarm's source digest.  A key without an exact fingerprint leaves the function as ``jax.jit`` makes it."""
    try:
        label = f"{name}:{fingerprint(key)}"
    except (TypeError, RecursionError) as exc:
        warnings.warn(f"jaxarm: {name}: not kept ({exc})", stacklevel=2)
        return jax.jit(fn)
    return _Kept(jax.jit(fn), hashlib.sha256(label.encode()).hexdigest(), name, ())
