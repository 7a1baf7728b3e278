"""Classical analysis of the decoupled linear joint model J theta'' + B theta' = u - r d (3.4-53).

Everything is vectorised: J, B, r and the gains may be arrays of any
broadcastable shape (a grid of 10^5 gain sets is one call).  Polynomials are
coefficient arrays in descending powers along the last axis.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _stack(*coeffs):
    return jnp.stack(jnp.broadcast_arrays(*[jnp.asarray(c, dtype=jnp.result_type(float, *coeffs)) for c in coeffs]),
                     axis=-1)


def pd_characteristic(J, B, kp, kv):
    """Delta(s) = J s^2 + (B + kv) s + kp (3.4-56)."""
    return _stack(J, B + kv, kp)


def pid_characteristic(J, B, kp, kv, ki):
    """Delta_1(s) = J s^3 + (B + kv) s^2 + kp s + ki (3.4-61)."""
    return _stack(J, B + kv, kp, ki)


def natural_frequency_damping(J, B, kp, kv):
    """omega_n = sqrt(kp / J) and zeta = (B + kv) / (2 sqrt(kp J)) of (3.4-56)."""
    return jnp.sqrt(kp / J), (B + kv) / (2 * jnp.sqrt(kp * J))


def critical_gains(wn, J=1.0, B=0.0):
    """PD gains with a double pole at -wn: kp = J wn^2, kv = 2 J wn - B.

    With J = 1, B = 0 these are the book's kp = wn^2, kv = 2 wn (Example 3.4-4, eq. 2).
    """
    return J * wn**2, 2 * J * wn - B


def routh_ki_bound(J, B, kp, kv):
    """Largest stable integral gain of PID joint control: ki < (B + kv) kp / J (3.4-62)."""
    return (B + kv) * kp / J


def routh_hurwitz_stable(poly):
    """Routh-Hurwitz test of a real polynomial of degree 2 or 3 (descending coefficients).

    Degree 2: all coefficients of one sign.  Degree 3 (a3 s^3 + a2 s^2 + a1 s + a0):
    all coefficients of one sign and a2 a1 > a3 a0 -- for (3.4-61) this is
    J > 0, B + kv > 0, kp > 0, ki > 0 and (3.4-62).
    """
    poly = jnp.asarray(poly)
    p = poly * jnp.sign(poly[..., :1])
    positive = jnp.all(p > 0, axis=-1)
    if poly.shape[-1] == 3:
        return positive
    if poly.shape[-1] == 4:
        return positive & (p[..., 1] * p[..., 2] > p[..., 0] * p[..., 3])
    raise ValueError(f"poly must have degree 2 or 3 (got {poly.shape[-1] - 1})")


def _quadratic_roots(a, b, c):
    a, b, c = (x.astype(jnp.result_type(x, jnp.complex64)) for x in (a, b, c))
    disc = jnp.sqrt(b * b - 4 * a * c)
    # the root formula that avoids cancellation
    sgn = jnp.where(jnp.real(jnp.conj(b) * disc) >= 0, 1.0, -1.0)
    qq = -0.5 * (b + sgn * disc)
    qq = jnp.where(qq == 0, 1e-300 if qq.dtype == jnp.complex128 else 1e-30, qq)
    r1 = qq / a
    r2 = jnp.where(c == 0, 0.0, c / qq)
    return jnp.stack([r1, r2], axis=-1)


def _real_cubic_root(a, b, c, d):
    """One real root of a s^3 + b s^2 + c s + d (a != 0), Cardano / trigonometric, Newton-polished."""
    p_, q_, r_ = b / a, c / a, d / a
    shift = p_ / 3
    p = q_ - p_**2 / 3
    q = 2 * p_**3 / 27 - p_ * q_ / 3 + r_
    disc = (q / 2) ** 2 + (p / 3) ** 3
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    one = jnp.cbrt(-q / 2 + sq) + jnp.cbrt(-q / 2 - sq)
    m = 2 * jnp.sqrt(jnp.maximum(-p / 3, 0.0))
    arg = jnp.clip(jnp.where(m > 0, 3 * q / (jnp.where(m > 0, p, 1.0) * jnp.where(m > 0, m, 1.0)), 0.0), -1, 1)
    three = m * jnp.cos(jnp.arccos(arg) / 3)
    t = jnp.where(disc > 0, one, three) - shift
    for _ in range(3):
        f = ((a * t + b) * t + c) * t + d
        df = (3 * a * t + 2 * b) * t + c
        t = t - jnp.where(df != 0, f / jnp.where(df != 0, df, 1.0), 0.0)
    return t


def poles(poly):
    """Roots of a degree-2 or degree-3 polynomial, closed form, vectorised (complex)."""
    poly = jnp.asarray(poly)
    if poly.shape[-1] == 3:
        return _quadratic_roots(poly[..., 0], poly[..., 1], poly[..., 2])
    if poly.shape[-1] == 4:
        a, b, c, d = (poly[..., i] for i in range(4))
        t = _real_cubic_root(a, b, c, d)
        # deflate: a s^3 + b s^2 + c s + d = (s - t)(a s^2 + (b + a t) s + (c + (b + a t) t))
        b2 = b + a * t
        c2 = c + b2 * t
        rest = _quadratic_roots(a, b2, c2)
        return jnp.concatenate([t[..., None].astype(rest.dtype), rest], axis=-1)
    raise ValueError(f"poly must have degree 2 or 3 (got {poly.shape[-1] - 1})")


def steady_state_error_bound(kp, g_b, r=1.0):
    """PD set-point error bound e_ss < r g_b / kp (3.4-57)."""
    return r * g_b / kp


def pd_transfer(J, B, kp, kv, r=1.0):
    """(numerator, denominator) of theta/theta_d = kp/Delta and theta/d = -r/Delta (3.4-55)."""
    den = pd_characteristic(J, B, kp, kv)
    return (_stack(0.0 * kp, kp), den), (_stack(0.0 * kp, -r * jnp.ones_like(den[..., 0])), den)


def pid_transfer(J, B, kp, kv, ki, r=1.0):
    """theta/theta_d = (kp s + ki)/Delta_1 and theta/d = -r s/Delta_1 (3.4-60)."""
    den = pid_characteristic(J, B, kp, kv, ki)
    z = 0.0 * den[..., 0]
    return (_stack(z, kp, ki), den), (_stack(-r + z, z, z), den)


def frequency_response(num, den, omega):
    """H(j omega) for numerator/denominator coefficient arrays (descending powers)."""
    s = 1j * jnp.asarray(omega)
    horner = lambda c: jax.lax.fori_loop(
        0, c.shape[-1], lambda i, acc: acc * s + c[..., i, None], jnp.zeros(c.shape[:-1] + s.shape, s.dtype)
    )
    return horner(jnp.asarray(num)) / horner(jnp.asarray(den))


def step_response(num, den, t):
    """Unit-step response of num/den (strictly proper or proper) on the uniform grid t (t[0] = 0).

    Exact discretisation of the controllable canonical state space (matrix
    exponential), so it is exact up to rounding at any step size.
    """
    num, den = jnp.asarray(num), jnp.asarray(den)
    t = jnp.asarray(t)

    def one(num, den):
        n = den.shape[-1] - 1
        a = den / den[0]
        b = jnp.concatenate([jnp.zeros(n + 1 - num.shape[-1]), num]) / den[0]
        d = b[0]
        c = (b[1:] - d * a[1:])[::-1]  # state x = (y, y', ...) of 1/den
        A = jnp.zeros((n, n)).at[:-1, 1:].set(jnp.eye(n - 1)).at[-1].set(-a[1:][::-1])
        Bv = jnp.zeros(n).at[-1].set(1.0)
        h = t[1] - t[0]
        M = jax.scipy.linalg.expm(jnp.block([[A, Bv[:, None]], [jnp.zeros((1, n + 1))]]) * h)
        Ad, Bd = M[:n, :n], M[:n, n]

        def stepf(x, _):
            return Ad @ x + Bd, c @ x + d

        return jax.lax.scan(stepf, jnp.zeros(n), None, length=t.shape[0])[1]

    batch = den.shape[:-1]
    if not batch:
        return one(num, den)
    f = one
    for _ in batch:
        f = jax.vmap(f)
    return f(jnp.broadcast_to(num, batch + num.shape[-1:]), den)
