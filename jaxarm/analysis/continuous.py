"""The continuous decoupled joint J theta'' + B theta' = u - r d (3.4-53): characteristic polynomials,
the Routh bound on ki, poles, transfer functions, frequency and step responses, continuous margins.

Everything is vectorised: J, B, r and the gains may be arrays of any
broadcastable shape (a grid of 10^5 gain sets is one call).  Polynomials are
coefficient arrays in descending powers along the last axis.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxarm.linalg import expm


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


def _cubic_roots(a, b, c, d):
    """Roots of a s^3 + b s^2 + c s + d (a != 0): eigenvalues of the companion matrix, Newton-polished.

    The eigenvalue route (LAPACK's balanced QR, as ``numpy.roots``) keeps its
    accuracy on near-double and triple roots and on roots spread over many
    orders of magnitude, where a closed form (Cardano) cancels and deflating
    by one inexact root spoils the other two.  Each root then gets up to two
    Newton steps on the original polynomial, each kept only where it lowers
    the residual (near a multiple root Newton may wander; then the eigenvalue
    stands).
    """
    cdt = jnp.result_type(a, jnp.complex64)
    p = jnp.stack([b / a, c / a, d / a], axis=-1)
    C = jnp.zeros(p.shape[:-1] + (3, 3), p.dtype)
    C = C.at[..., 0, :].set(-p).at[..., 1, 0].set(1.0).at[..., 2, 1].set(1.0)
    r = jnp.linalg.eigvals(C).astype(cdt)
    coef = [x[..., None].astype(cdt) for x in (a, b, c, d)]

    def resid(z):
        return ((coef[0] * z + coef[1]) * z + coef[2]) * z + coef[3]

    for _ in range(2):
        f = resid(r)
        df = (3 * coef[0] * r + 2 * coef[1]) * r + coef[2]
        ok = df != 0
        z = r - jnp.where(ok, f / jnp.where(ok, df, 1.0), 0.0)
        r = jnp.where(jnp.abs(resid(z)) < jnp.abs(f), z, r)
    return r


def poles(poly):
    """Roots of a degree-2 or degree-3 polynomial, vectorised (complex).

    Degree 2: the cancellation-free quadratic formula.  Degree 3: companion-matrix
    eigenvalues with Newton polishing (:func:`_cubic_roots`); tested against
    ``numpy.roots`` on near-double and triple roots, roots over 6 orders of
    magnitude and nearly marginal loops.  Uses ``jnp.linalg.eigvals``, which
    JAX provides on CPU.
    """
    poly = jnp.asarray(poly)
    if poly.shape[-1] == 3:
        return _quadratic_roots(poly[..., 0], poly[..., 1], poly[..., 2])
    if poly.shape[-1] == 4:
        return _cubic_roots(*(poly[..., i] for i in range(4)))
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
    return (_stack(z, kp, ki), den), (_stack(z, -r + z, z), den)  # -r s / Delta_1 (3.4-60)


def frequency_response(num, den, omega):
    """H(j omega) for numerator/denominator coefficient arrays (descending powers)."""
    s = 1j * jnp.asarray(omega)
    horner = lambda c: jax.lax.fori_loop(
        0, c.shape[-1], lambda i, acc: acc * s + c[..., i, None], jnp.zeros(c.shape[:-1] + s.shape, s.dtype)
    )
    return horner(jnp.asarray(num)) / horner(jnp.asarray(den))


def step_response(num, den, t):
    """Unit-step response of num/den (strictly proper or proper) on the uniform grid t (t[0] = 0).

    Exact discretisation (matrix exponential, :func:`expm`) of the controllable
    canonical state space, with time rescaled so the characteristic polynomial's
    coefficients are of one size (s = sigma s', sigma = |a_n / a_0|^(1/n)), then
    one matrix-vector product per sample.  No discretisation error at any
    step size; rounding grows with the conditioning of the poles and with the
    phase the response turns through.  Against a 50-digit partial-fraction
    reference (tested, float64): about 1e-15 of max|y| on the book's PID loop and on
    poles spread over 4 orders of magnitude, about 1e-11 with a near-double pole
    pair 6 orders below a fast pole, and below 1e-9 on a loop of damping ratio
    4e-5 over 21,000 cycles sampled every 200 cycles or every 1/5 cycle.
    """
    num, den = jnp.asarray(num), jnp.asarray(den)
    t = jnp.asarray(t)

    def one(num, den):
        n = den.shape[-1] - 1
        a = den / den[0]
        b = jnp.concatenate([jnp.zeros(n + 1 - num.shape[-1]), num]) / den[0]
        d = b[0]
        c = (b[1:] - d * a[1:])[::-1]  # state x = (y, y', ...) of 1/den
        # state scaling x = S x', S = diag(sigma^i): the companion matrix of the time-rescaled polynomial
        sigma = jnp.where(a[-1] != 0, jnp.abs(a[-1]) ** (1.0 / n), 1.0)
        scale = sigma ** jnp.arange(n)
        A = jnp.zeros((n, n)).at[:-1, 1:].set(sigma * jnp.eye(n - 1))
        A = A.at[-1].set(-a[1:][::-1] * scale / sigma ** (n - 1))
        Bv = jnp.zeros(n).at[-1].set(1.0 / sigma ** (n - 1))
        c = c * scale
        h = t[1] - t[0]
        M = expm(jnp.block([[A, Bv[:, None]], [jnp.zeros((1, n + 1))]]) * h)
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


@functools.partial(jax.jit, static_argnames="bisections")
def continuous_margins(J, B, kp, kv, ki=0.0, *, bisections=80):
    """Phase margin (deg), crossover frequency (rad/s) and delay margin (s) of the continuous loop.

    L(s) = (kv s + kp + ki/s) / (J s^2 + B s): the loop of (3.4-55)/(3.4-60) broken at
    the plant input.  Its gain margin is infinite for J, B >= 0 (more gain only
    speeds the loop up); the delay margin PM/omega_c is what sampling and
    measurement delay eat into.
    """
    def mag2(w, J, B, kp, kv, ki):
        return (kp**2 + (kv * w - ki / w) ** 2) / ((J * w**2) ** 2 + (B * w) ** 2)

    def one(J, B, kp, kv, ki):
        def body(_, ab):
            a, b = ab
            mid = jnp.sqrt(a * b)
            above = mag2(mid, J, B, kp, kv, ki) > 1
            return jnp.where(above, mid, a), jnp.where(above, b, mid)

        a, b = jax.lax.fori_loop(0, bisections, body, (jnp.asarray(1e-6, J.dtype), jnp.asarray(1e9, J.dtype)))
        wc = jnp.sqrt(a * b)
        L = (kp + 1j * (kv * wc - ki / wc)) / (-J * wc**2 + 1j * B * wc)
        pm = jnp.pi + jnp.angle(L)
        pm = jnp.where(pm > jnp.pi, pm - 2 * jnp.pi, pm)
        return jnp.degrees(pm), wc, jnp.where(pm > 0, pm / wc, 0.0)

    J, B, kp, kv, ki = (jnp.asarray(v, jnp.result_type(float, J, B, kp, kv, ki)) for v in (J, B, kp, kv, ki))
    pm, wc, dm = jnp.vectorize(one)(J, B, kp, kv, ki)
    return {"phase_margin_deg": pm, "crossover": wc, "delay_margin_s": dm}
