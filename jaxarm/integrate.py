"""Fixed-step integration."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxarm._pytree import tied_to


def rk4_step(f, t, x, h, unroll: bool = True):
    """One classical 4th-order Runge-Kutta step of x' = f(t, x) (the book's TRESP, App. B).

    ``unroll=False`` evaluates the four stages in a loop of one ``f``: the same
    arithmetic, with ``f`` compiled once instead of four times (for the PUMA 560,
    whose dynamics are a large program, its rollout compiled about 2.7 times faster for
    10 % more run time; for a small arm the loop costs more than it saves).
    """
    if unroll:
        k1 = f(t, x)
        k2 = f(t + h / 2, jax.tree.map(lambda a, b: a + h / 2 * b, x, k1))
        k3 = f(t + h / 2, jax.tree.map(lambda a, b: a + h / 2 * b, x, k2))
        k4 = f(t + h, jax.tree.map(lambda a, b: a + h * b, x, k3))
        return jax.tree.map(lambda a, b1, b2, b3, b4: a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4), x, k1, k2, k3, k4)
    dtype = jnp.result_type(*jax.tree.leaves(x))
    c = jnp.asarray([0.0, 0.5, 0.5, 1.0], dtype)  # stage times and weights of the classical tableau
    w = jnp.asarray([1.0, 2.0, 2.0, 1.0], dtype) / 6

    def stage(carry, cw):
        k, acc = carry
        ci, wi = cw
        k = f(t + ci * h, jax.tree.map(lambda a, b: a + ci * h * b, x, k))
        return (k, jax.tree.map(lambda s, b: s + wi * b, acc, k)), None

    # the stage carry tied to x: batched, and with a tangent, wherever x is, so that every vmap and jvp
    # layer traces the stages once (zeros alone would be found batched only after a first pass)
    zero = tied_to(jax.tree.map(jnp.zeros_like, x), x)
    (_, acc), _ = jax.lax.scan(stage, (zero, zero), (c, w))
    return jax.tree.map(lambda a, s: a + h * s, x, acc)
