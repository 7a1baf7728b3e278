"""sin and cos as plain arithmetic, so that the rollout's loops vectorise.

XLA's CPU backend lowers ``jnp.sin``/``jnp.cos`` to calls of a scalar
routine: a fused loop that contains one is not vectorised, so every other
operation of the arm's dynamics in that loop runs one element at a time too.
:func:`sincos` computes both from a Cody-Waite reduction by pi/2 and the
minimax polynomials of the Cephes library (``sinf``/``cosf`` in float32,
``sin``/``cos`` in float64) on [-pi/4, pi/4], written in ``jnp`` arithmetic:
the loops stay SIMD, the reduction is shared by sin and cos, and the result is
within a few units in the last place of the correctly rounded values for
|x| up to 8192 (float32) or 1e9 (float64) -- far beyond the arm's state
bound.  Its derivative is defined exactly (d sin = cos dx, d cos = -sin dx),
so gradients do not differentiate the polynomials.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np

# pi/2 split into three parts whose leading ones have few significant bits, so
# k * part is exact for every quadrant count k in the accurate range.
_PIO2_F32 = (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8)
_PIO2_F64 = (1.57079625129699707031e0, 7.54978941586159635336e-8, 5.39030285815811905290e-15)

# Cephes: sin r = r + r^3 P(r^2), cos r = 1 - r^2/2 + r^4 Q(r^2), |r| <= pi/4 (highest power first).
_SIN_F32 = (-1.9515295891e-4, 8.3321608736e-3, -1.6666654611e-1)
_COS_F32 = (2.443315711809948e-5, -1.388731625493765e-3, 4.166664568298827e-2)
_SIN_F64 = (
    1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6,
    -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1,
)
_COS_F64 = (
    -1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7,
    2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2,
)


def _horner(z, coefs, dtype):
    acc = jnp.asarray(coefs[0], dtype)
    for c in coefs[1:]:
        acc = acc * z + jnp.asarray(c, dtype)
    return acc


MODES = ("auto", "arithmetic", "native")


def mode() -> str:
    """How :func:`sincos` computes: ``"arithmetic"`` (the polynomials) or ``"native"`` (jnp.sin, jnp.cos).

    ``JAXARM_TRIG`` = arithmetic | native | auto (default).  ``auto`` is
    arithmetic where JAX's default backend is the CPU, where it was measured to
    vectorise the loops (4.9x on a bare rollout), and native elsewhere: a GPU's
    own sin and cos do not stop its kernels from being parallel, so there the
    code keeps XLA's defaults.  Decided when a function is traced.
    """
    m = os.environ.get("JAXARM_TRIG", "auto")
    if m not in MODES:
        raise ValueError(f"JAXARM_TRIG must be one of {MODES} (got {m!r})")
    if m == "auto":
        return "arithmetic" if jax.default_backend() == "cpu" else "native"
    return m


def sincos(x):
    """(sin x, cos x), elementwise, in the floating dtype of ``x`` (:func:`mode` says how)."""
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    if mode() == "native":
        return jnp.sin(x), jnp.cos(x)
    return _sincos(x)


@jax.custom_jvp
def _sincos(x):
    """(sin x, cos x) of a floating ``x`` by the Cody-Waite reduction and the Cephes polynomials."""
    dtype = x.dtype
    wide = dtype == jnp.float64
    pio2 = _PIO2_F64 if wide else _PIO2_F32
    if not wide and dtype != jnp.float32:  # half precisions: compute in float32
        s, c = _sincos(x.astype(jnp.float32))
        return s.astype(dtype), c.astype(dtype)
    k = jnp.round(x * jnp.asarray(2 / np.pi, dtype))
    r = x
    for part in pio2:
        r = r - k * jnp.asarray(part, dtype)
    z = r * r
    s = r + r * z * _horner(z, _SIN_F64 if wide else _SIN_F32, dtype)
    c = 1 - 0.5 * z + z * z * _horner(z, _COS_F64 if wide else _COS_F32, dtype)
    # quadrant n = k mod 4: sin x = (s, c, -s, -c)[n], cos x = (c, -s, -c, s)[n]
    n = k.astype(jnp.int32)
    odd = (n & 1) == 1
    sin_x = jnp.where(odd, c, s)
    cos_x = jnp.where(odd, s, c)
    sin_x = jnp.where((n & 2) == 2, -sin_x, sin_x)
    cos_x = jnp.where(((n + 1) & 2) == 2, -cos_x, cos_x)
    return sin_x, cos_x


@_sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = _sincos(x)
    return (s, c), (c * dx, -s * dx)


def sin(x):
    """sin x through :func:`sincos`."""
    return sincos(x)[0]


def cos(x):
    """cos x through :func:`sincos`."""
    return sincos(x)[1]
