"""Frozen dataclasses that are JAX pytrees.

Fields listed in ``static`` go into the tree structure (hashable, compared by
value, never traced); every other field is a leaf.  Unflattening bypasses
``__init__``/``__post_init__``, so validation in ``__post_init__`` runs only
when a user builds the object, never on tracers inside a transformation.
"""

from __future__ import annotations

import ast
import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


def _aux_bytes(aux) -> bytes:
    """A node's static fields as text that reads back equal (literals only), for jax.export's calling
    convention (jaxarm.programs keeps exported programs whose arguments are these dataclasses)."""
    text = repr(aux)
    if ast.literal_eval(text) != aux:
        raise TypeError(f"static fields {text} do not read back from their text")
    return text.encode()


def _serializable(cls) -> None:
    try:
        jax.export.register_pytree_node_serialization(
            cls, serialized_name=f"{cls.__module__}.{cls.__qualname__}", serialize_auxdata=_aux_bytes,
            deserialize_auxdata=lambda b: ast.literal_eval(b.decode()))
    except ValueError:  # already registered (a module loaded twice)
        pass


def pytree_dataclass(cls=None, *, static: tuple[str, ...] = ()):
    def wrap(cls):
        data: list[str] = []
        user_post_init = getattr(cls, "__post_init__", None)

        def __post_init__(self):
            # Sequences given for numeric fields become arrays (one leaf each).
            for n in data:
                v = getattr(self, n)
                if isinstance(v, (tuple, list)):
                    object.__setattr__(self, n, np.asarray(v, dtype=float))
            if user_post_init is not None:
                user_post_init(self)

        cls.__post_init__ = __post_init__
        cls = dataclasses.dataclass(frozen=True)(cls)
        names = [f.name for f in dataclasses.fields(cls)]
        data[:] = [n for n in names if n not in static]
        meta = tuple(n for n in names if n in static)

        def flatten_with_keys(obj):
            children = [(jax.tree_util.GetAttrKey(n), getattr(obj, n)) for n in data]
            return children, tuple(getattr(obj, n) for n in meta)

        def flatten(obj):
            return [getattr(obj, n) for n in data], tuple(getattr(obj, n) for n in meta)

        def unflatten(aux, children):
            obj = object.__new__(cls)
            for n, v in zip(data, children):
                object.__setattr__(obj, n, v)
            for n, v in zip(meta, aux):
                object.__setattr__(obj, n, v)
            return obj

        jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten)
        _serializable(cls)
        return cls

    return wrap if cls is None else wrap(cls)


def is_concrete(x: Any) -> bool:
    return not isinstance(x, jax.core.Tracer)


def check_number(name: str, value: Any) -> None:
    """TypeError unless a concrete value is a real number or an array of them (``None``, strings,
    booleans and objects are refused where the object is made, not deep inside tracing)."""
    if not is_concrete(value) or isinstance(value, jax.Array):
        if isinstance(value, jax.Array) and not jax.numpy.issubdtype(value.dtype, jax.numpy.number):
            raise TypeError(f"{name} must be a number or an array of numbers (got dtype {value.dtype})")
        return
    if value is None or isinstance(value, (str, bytes, bool, np.bool_)):
        raise TypeError(f"{name} must be a number or an array of numbers (got {type(value).__name__} {value!r})")
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number or an array of numbers (got {type(value).__name__})") from None
    if arr.dtype.kind not in "iuf":
        raise TypeError(f"{name} must be a number or an array of numbers (got {type(value).__name__} {value!r})")


def check_scalar(name: str, value: Any) -> None:
    """A real scalar (TypeError for a wrong type, ValueError for an array)."""
    check_number(name, value)
    if np.ndim(value) != 0:
        raise ValueError(f"{name} must be a scalar (got shape {np.shape(value)})")


def check_finite(name: str, value: Any) -> None:
    """Raise if a concrete value holds NaN or inf, TypeError if it is not numeric; ``None``
    (an optional value left out) and tracers are left alone."""
    if value is None or not is_concrete(value) or callable(value):
        return
    check_number(name, value)
    arr = np.asarray(value)
    if arr.dtype.kind in "fc" and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (got {arr.tolist()})")


def check_positive(name: str, value: Any, *, allow_zero: bool = False) -> None:
    """Raise unless every element of a concrete value is > 0 (or >= 0)."""
    if not is_concrete(value):
        return
    check_number(name, value)
    check_finite(name, value)
    arr = np.asarray(value)
    bad = arr < 0 if allow_zero else arr <= 0
    if np.any(bad):
        rng = "[0, inf)" if allow_zero else "(0, inf)"
        raise ValueError(f"{name} must be in {rng} (got {arr.tolist()})")


def check_interval(name: str, value: Any, lo: float, hi: float) -> None:
    """Raise unless a concrete value is a finite number (or array) with every element in [lo, hi]."""
    check_number(name, value)
    check_finite(name, value)
    if is_concrete(value) and not np.all((np.asarray(value) >= lo) & (np.asarray(value) <= hi)):
        raise ValueError(f"{name} must be in [{lo:g}, {hi:g}] (got {np.asarray(value).tolist()})")


def check_shape(name: str, value: Any, n: int) -> None:
    """Per-joint quantities are scalars (broadcast) or length-n vectors."""
    shape = np.shape(value)
    if shape not in ((), (n,)):
        raise ValueError(
            f"{name} must be a scalar or have shape ({n},) for {n} joints (got shape {shape})"
        )


def check_period(name: str, period: float, dt: float) -> int:
    """Return period/dt as an int, or raise if it is not a whole number of steps."""
    ratio = period / dt
    k = int(round(ratio))
    if k < 1 or not math.isclose(ratio, k, rel_tol=1e-9, abs_tol=1e-9):
        raise ValueError(
            f"{name} must be a whole multiple (>= 1) of dt={dt} (got {period}, ratio {ratio:.6g})"
        )
    return k


def components(a):
    """The rows of ``a`` along its first axis, as a list of arrays of one dimension fewer.

    ``list(a)`` or ``a[i]`` would do the same forward, but each index transposes
    (in reverse mode) to a zero-padded copy of the whole array, and the copies
    are summed: under ``vmap`` that is one strided (batch, n) loop per
    component, into which XLA duplicates the primal arithmetic.  ``lax.split``
    transposes to one concatenation of the components' cotangents.
    """
    a = jnp.asarray(a)
    return [jnp.squeeze(p, 0) for p in jax.lax.split(a, (1,) * a.shape[0])]


def tied_to(tree, *sources):
    """``tree`` with every leaf made to depend, by adding an exact zero, on every floating leaf of ``sources``.

    A loop's initial carry (zeros, the start state) often depends on none of the rollout's
    inputs, so ``vmap`` first treats it as unbatched and ``jvp`` as having no tangent, and
    the scan's rules then trace its body again, once per carry found to change: each
    layer of ``vmap`` (over gains, tangents, scenarios) and of ``jvp`` runs its fixpoint a
    second or third time.  A carry tied to the inputs is batched (and has a tangent) from
    the start wherever one of them is, so every layer traces the body once.  The added
    term is ``0 * x`` of the finite part of each input (an infinite torque limit adds 0,
    not NaN); its value is exactly zero and its cost a few operations before the loop.
    """
    parts = [jnp.sum(jnp.where(jnp.isfinite(x), x, 0) * 0) for x in jax.tree.leaves(sources)
             if jnp.issubdtype(jnp.result_type(x), jnp.floating)]
    if not parts:
        return tree
    zero = sum(parts[1:], parts[0])

    def tie(a):
        kind = jnp.result_type(a)
        if kind == jnp.bool_:
            return a | (zero != 0)
        if jnp.issubdtype(kind, jnp.number):  # floating and integer leaves alike
            return a + zero.astype(kind)
        return a

    return jax.tree.map(tie, tree)
