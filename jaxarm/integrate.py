"""Fixed-step integration."""

from __future__ import annotations

import jax


def rk4_step(f, t, x, h):
    """One classical 4th-order Runge-Kutta step of x' = f(t, x) (the book's TRESP, App. B)."""
    k1 = f(t, x)
    k2 = f(t + h / 2, jax.tree.map(lambda a, b: a + h / 2 * b, x, k1))
    k3 = f(t + h / 2, jax.tree.map(lambda a, b: a + h / 2 * b, x, k2))
    k4 = f(t + h, jax.tree.map(lambda a, b: a + h * b, x, k3))
    return jax.tree.map(lambda a, b1, b2, b3, b4: a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4), x, k1, k2, k3, k4)
