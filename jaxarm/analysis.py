"""Classical analysis of the decoupled linear joint model J theta'' + B theta' = u - r d (3.4-53).

Everything is vectorised: J, B, r and the gains may be arrays of any
broadcastable shape (a grid of 10^5 gain sets is one call).  Polynomials are
coefficient arrays in descending powers along the last axis.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np


from jaxarm.linalg import expm, host_radius, lu_solve, power_radius  # noqa: F401  (public here too)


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


# ---------------------------------------------------------------------------
# The sampled loop: the decoupled joint under zero-order hold at period T
# ---------------------------------------------------------------------------


def _phi(x):
    """phi1 = (1 - e^-x)/x and phi2 = (x - 1 + e^-x)/x^2, accurate as x -> 0 (series below 0.5)."""
    small = jnp.abs(x) < 0.5
    xs = jnp.where(small, 1.0, x)
    s1 = s2 = 0.0
    term = jnp.ones_like(x)  # (-x)^k / k!
    for k in range(14):
        s1 = s1 + term / (k + 1)
        s2 = s2 + term / ((k + 1) * (k + 2))
        term = term * (-x) / (k + 1)
    phi1 = jnp.where(small, s1, -jnp.expm1(-xs) / xs)
    phi2 = jnp.where(small, s2, (xs + jnp.expm1(-xs)) / xs**2)
    return phi1, phi2


def zoh_joint(J, B, T):
    """Exact zero-order-hold discretisation of J theta'' + B theta' = u (3.4-53 with d = 0).

    Returns (Ad, Bd): x_{k+1} = Ad x_k + Bd u_k for x = (theta, theta'), with
    a = B/J: Ad = [[1, T phi1(aT)], [0, e^{-aT}]], Bd = (T^2 phi2(aT), T phi1(aT))/J.
    """
    J, B, T = jnp.broadcast_arrays(*(jnp.asarray(v, jnp.result_type(float, J, B, T)) for v in (J, B, T)))
    x = B / J * T
    phi1, phi2 = _phi(x)
    one, zero = jnp.ones_like(x), jnp.zeros_like(x)
    Ad = jnp.stack([jnp.stack([one, T * phi1], -1), jnp.stack([zero, jnp.exp(-x)], -1)], -2)
    Bd = jnp.stack([T**2 * phi2 / J, T * phi1 / J], -1)
    return Ad, Bd


def zoh_arm(M, B, T):
    """Exact zero-order-hold discretisation of the linearised arm M q'' + B q' = u about a configuration.

    M (n, n) (positive definite), B (n, n); returns Ad (2n, 2n), Bd (2n, n) with
    x_{k+1} = Ad x_k + Bd u_k, x = (q, q'), from the matrix exponential of the
    augmented system.  For n = 1 it equals :func:`zoh_joint`.
    """
    M, B = jnp.asarray(M), jnp.asarray(B)
    n = M.shape[-1]
    Minv = lu_solve(M, jnp.eye(n, dtype=M.dtype))  # no LAPACK call (jaxarm.linalg)
    z, eye = jnp.zeros((n, n), M.dtype), jnp.eye(n, dtype=M.dtype)
    aug = jnp.block([[z, eye, z], [z, -Minv @ B, Minv], [z, z, z]])
    E = expm(aug * T)
    return E[: 2 * n, : 2 * n], E[: 2 * n, 2 * n:]


VELOCITY_SOURCES = ("measured", "difference")


def _check_loop(delay, velocity):
    if velocity not in VELOCITY_SOURCES:
        raise ValueError(f"velocity must be one of {VELOCITY_SOURCES} (got {velocity!r})")
    if int(delay) != delay or delay < 0:
        raise ValueError(f"delay must be a whole number of samples >= 0 (got {delay!r})")
    return int(delay)


def loop_matrix(Ad, Bd, kp, kv, ki, T, *, delay=0, velocity="measured", rate_pole=0.0, integral=True, line=None):
    """Closed-loop matrix z_{k+1} = A z_k of n joints under sampled PD/PID control.

    Plant: x_{k+1} = Ad x_k + Bd u_k, x = (q, q') (:func:`zoh_arm`, :func:`zoh_joint`).
    The law of the rollout, run every T on measurements delayed by ``delay``
    samples, per joint: u_k = kp e_k + kv r_k + ki eps_k (3.4-59) with
    eps_{k+1} = eps_k + T e_k (the rollout's forward-Euler integrator), e the
    measured error and r the measured rate or, with ``velocity="difference"``,
    the filtered difference v_k = p v_{k-1} + (1 - p)(e_k - e_{k-1})/T of
    :mod:`jaxarm.sensors`.  kp, kv, ki are (n,).  State blocks of n: q, q',
    eps (PID only), a delay line of ``line`` samples of (q, q') (static;
    default ``delay``, which may then be traced: unused taps add only zero
    eigenvalues), and the rate filter's (last position, last rate).
    """
    if line is None:
        line = _check_loop(delay, velocity)
    elif velocity not in VELOCITY_SOURCES:
        raise ValueError(f"velocity must be one of {VELOCITY_SOURCES} (got {velocity!r})")
    Ad, Bd = jnp.asarray(Ad), jnp.asarray(Bd)
    n = Bd.shape[-1]
    dtype = Ad.dtype
    blocks = 2 + int(integral) + 2 * line + (2 if velocity == "difference" else 0)
    b_eps, b_line = 2, 2 + int(integral)  # line slot j (1..line) is blocks b_line + 2(j-1), +1
    b_filt = b_line + 2 * line
    eye = jnp.eye(n, dtype=dtype)
    E = lambda b: jnp.kron(jax.nn.one_hot(b, blocks, dtype=dtype)[None, :], eye)  # (n, blocks n) selector
    th, om = E(0), E(1)
    if line == 0:
        m_th, m_om = th, om
    else:
        tap = jnp.where(delay == 0, 0, b_line + 2 * (jnp.asarray(delay) - 1))
        m_th, m_om = E(tap), E(tap + 1)
    if velocity == "difference":
        r = rate_pole * E(b_filt + 1) + (1 - rate_pole) / T * (m_th - E(b_filt))
    else:
        r = m_om
    kp, kv, ki = (jnp.broadcast_to(jnp.asarray(k, dtype), (n,))[:, None] for k in (kp, kv, ki))
    u = -kp * m_th - kv * r  # regulation about 0: e = -q
    if integral:
        u = u + ki * E(b_eps)
    x = jnp.concatenate([th, om])
    rows = [Ad @ x + Bd @ u]
    if integral:
        rows.append(E(b_eps) - T * m_th)
    for j in range(line):
        rows.append(x if j == 0 else jnp.concatenate([E(b_line + 2 * (j - 1)), E(b_line + 2 * (j - 1) + 1)]))
    if velocity == "difference":
        rows += [m_th, r]
    return jnp.concatenate(rows)


def sampled_loop_matrix(J, B, kp, kv, ki, T, *, delay=0, velocity="measured", rate_pole=0.0, integral=True,
                        line=None):
    """:func:`loop_matrix` of one decoupled joint J theta'' + B theta' = u (scalars)."""
    Ad, Bd = zoh_joint(J, B, T)
    return loop_matrix(Ad, Bd[:, None], kp, kv, ki, T, delay=delay, velocity=velocity, rate_pole=rate_pole,
                       integral=integral, line=line)


def spectral_radius(J, B, kp, kv, ki, T, *, delay=0, velocity="measured", rate_pole=0.0, integral=True):
    """max |eig| of the sampled joint loop (< 1: stable), vectorised over broadcast J, B, gains, T.

    A numpy array: the loop matrices are built by JAX, their eigenvalues found on the
    host (:func:`host_radius`), so this is not traceable; :func:`power_radius` is the
    differentiable radius."""
    _check_loop(delay, velocity)

    def one(J, B, kp, kv, ki, T, p):
        return sampled_loop_matrix(J, B, kp, kv, ki, T, delay=delay, velocity=velocity, rate_pole=p,
                                   integral=integral)

    return host_radius(jnp.vectorize(one, signature="(),(),(),(),(),(),()->(k,k)")(J, B, kp, kv, ki, T, rate_pole))


GAIN_GRID = (1e-3, 1e3, 121)  # log-spaced factors searched for the gain margins (1 is a grid point)
MARGIN_KEYS = ("spectral_radius", "gain_margin", "lower_gain_margin", "delay_margin")


def sampled_margins(J, B, kp, kv, ki, T, *, delay=0, velocity="measured", rate_pole=0.0, integral=True,
                    max_extra_delay=10, bisections=40):
    """Stability margins of the sampled joint loop, vectorised over broadcast J, B, gains, T.

    Returns a dict of arrays:

    spectral_radius      max |eig| at the given gains (< 1: stable)
    gain_margin          the factor g > 1 on all gains (kp, kv, ki together) at which the
                         loop first becomes unstable (inf if none up to 1e3); for a loop
                         unstable as given, the largest g < 1 at which it is stable (0 if none)
    lower_gain_margin    for a stable loop, the largest g < 1 at which it is unstable
                         (0 if none down to 1e-3: PID loops have one, from the Routh bound)
    delay_margin         extra whole samples of measurement delay the loop stays stable
                         with, up to ``max_extra_delay`` (-1 if unstable as given)
    """
    delay = _check_loop(delay, velocity)
    args = jnp.broadcast_arrays(*(jnp.asarray(v, jnp.result_type(float, J, B, kp, kv, ki, T))
                                  for v in (J, B, kp, kv, ki, T, rate_pole)))
    shape = args[0].shape
    flat = [a.reshape(-1) for a in args]
    Ad, Bd = zoh_joint(flat[0], flat[1], flat[5])
    out = _margins(Ad, Bd[..., None], flat[2][:, None], flat[3][:, None], flat[4][:, None], flat[5], flat[6],
                   delay=delay, velocity=velocity, integral=bool(integral), max_extra_delay=int(max_extra_delay),
                   bisections=int(bisections))
    return {k: o.reshape(shape) for k, o in zip(MARGIN_KEYS, out)}


@functools.partial(jax.jit, static_argnames=("delay", "velocity", "integral", "line"))
def _closed_loops(Ad, Bd, kp, kv, ki, T, rate_pole, factors, delays, *, delay, velocity, integral, line):
    """:func:`loop_matrix` of loops batched along axis 0 of every argument, each at the gain factors
    ``factors[i]`` (axis 1) and, where ``line`` is given, the delays ``delays[i]`` (same axis)."""
    def one(Ad, Bd, kp, kv, ki, T, p, gs, ds):
        def at(g, d):
            return loop_matrix(Ad, Bd, g * kp, g * kv, g * ki, T, delay=delay if line is None else d,
                               velocity=velocity, rate_pole=p, integral=integral, line=line)

        return jax.vmap(at)(gs, ds)

    return jax.vmap(one)(Ad, Bd, kp, kv, ki, T, rate_pole, factors, delays)


def _margins(Ad, Bd, kp, kv, ki, T, rate_pole, *, delay, velocity, integral, max_extra_delay, bisections):
    """:data:`MARGIN_KEYS` of loops batched along the first axis of every argument (numpy arrays).

    The closed-loop matrices come from one compiled program per shape (:func:`_closed_loops`), their
    radii from the host (:func:`host_radius`): the gain grid, then the three log-bisections (upper
    and lower gain margin, or the stable factor of an unstable loop) side by side, then the delays."""
    lo, hi, num = GAIN_GRID
    centre = num // 2
    P = Ad.shape[0]
    dtype = Ad.dtype
    loops = functools.partial(_closed_loops, Ad, Bd, kp, kv, ki, T, rate_pole, delay=delay, velocity=velocity,
                              integral=integral)
    no_delays = lambda shape: jnp.zeros(shape, jnp.int32)  # noqa: E731

    def radius(factors):
        factors = np.asarray(factors)
        return host_radius(loops(jnp.asarray(factors, dtype), no_delays(factors.shape), line=None))

    g = np.logspace(np.log10(lo), np.log10(hi), num)
    g[centre] = 1.0
    rho_grid = radius(np.broadcast_to(g, (P, num)))
    stable = rho_grid < 1
    idx = np.arange(num)
    nominal = stable[:, centre]
    up = np.min(np.where((idx > centre) & ~stable, idx, num), axis=1)  # first unstable factor above 1
    down = np.max(np.where((idx < centre) & ~stable, idx, -1), axis=1)  # last unstable factor below 1
    back = np.max(np.where((idx < centre) & stable, idx, -1), axis=1)  # unstable nominal: last stable below 1
    at = lambda i: g[np.clip(i, 0, num - 1)]  # noqa: E731
    a = np.stack([at(up - 1), at(down), at(back)], axis=1)  # (P, 3): stability differs between a and b
    b = np.stack([at(up), at(down + 1), at(back + 1)], axis=1)
    stable_at_a = np.array([True, False, True])
    for _ in range(bisections):
        mid = np.sqrt(a * b)
        same = (radius(mid) < 1) == stable_at_a
        a, b = np.where(same, mid, a), np.where(same, b, mid)
    switch = np.sqrt(a * b)
    gm_stable = np.where(up < num, switch[:, 0], np.inf)
    lgm = np.where(down >= 0, switch[:, 1], 0.0)
    gm_unstable = np.where(back >= 0, switch[:, 2], 0.0)
    # one matrix size for every extra delay: a line of delay + max_extra_delay taps
    js = np.broadcast_to(np.arange(max_extra_delay + 1), (P, max_extra_delay + 1))
    ok = host_radius(loops(jnp.ones(js.shape, dtype), jnp.asarray(delay + js, jnp.int32),
                           line=delay + max_extra_delay)) < 1
    dm = np.where(nominal, np.sum(np.cumprod(ok, axis=1), axis=1) - 1, -1)
    return (rho_grid[:, centre], np.where(nominal, gm_stable, gm_unstable), np.where(nominal, lgm, 0.0), dm)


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


# ---------------------------------------------------------------------------
# From a Simulation: inertia range, margins of its loop, torque feasibility
# ---------------------------------------------------------------------------

@functools.partial(jax.jit, static_argnames="points")
def configurations(sim, points: int = 256):
    """Joint configurations the loop passes through: q_d on a grid over the horizon, and x0."""
    t = jnp.linspace(0.0, sim.duration, points)
    n = sim.plant.n_joints
    qs = jax.vmap(lambda t: sim.trajectory(t).q * jnp.ones(n))(t)
    if sim.x0 is not None:
        qs = jnp.concatenate([qs, jnp.asarray(sim.x0, qs.dtype)[None, :n]])
    return qs


@jax.jit
def inertia_range(plant, qs):
    """(J_low, J_high) per joint, in plant-input units (M / input gain), over configurations ``qs``:
    the plant's :meth:`~jaxarm.arm.RigidArm.inertia_bounds` (J_low the smallest eigenvalue of
    b^-1/2 M(q) b^-1/2, J_high each joint's largest M_ii(q)/b_i; the range of (3.4-53) over the motion)."""
    return plant.inertia_bounds(qs)


def _law_kind(controller):
    """The law's declared linear-loop model (``Controller.loop_model``): "independent", "computed_torque",
    or None (no model: the margins are not available)."""
    from jaxarm.controllers import LOOP_MODELS

    model = getattr(controller, "loop_model", None)
    if model is not None and model not in LOOP_MODELS:
        raise ValueError(f"controller {controller.name!r}: loop_model must be one of {LOOP_MODELS} or None "
                         f"(got {model!r})")
    return model


class _Linear(NamedTuple):
    Ad: Any  # (P, 2n, 2n) per configuration
    Bd: Any  # (P, 2n, n)
    T: Any
    M: Any  # (P, n, n), b^-1 M(q) or I
    qs: Any  # (P, n) configurations
    B: Any  # (n,) damping credited, input units
    kind: str
    integral: bool


def _gains(gains, n, integral, dtype):
    from jaxarm.controllers import gains_of

    found = gains_of(gains)
    if found is None:
        raise TypeError(f"gains: the sampled-loop analysis needs the law's Gains (kp, kv, ki) in its parameters "
                        f"(got {type(gains).__name__})")
    gains = found
    vec = lambda x: jnp.broadcast_to(jnp.asarray(x, dtype), (n,))  # noqa: E731
    return vec(gains.kp), vec(gains.kv), (vec(gains.ki) if integral else jnp.zeros(n, dtype))


def _linearised(sim, points, B) -> Optional[_Linear]:
    """The ZOH-discretised linearised arm of ``sim`` at ``points`` configurations of its motion."""
    kind = _law_kind(sim.controller)
    if kind is None:
        return None
    n = sim.plant.n_joints
    dtype = jnp.result_type(float)
    vec = lambda x: jnp.broadcast_to(jnp.asarray(x, dtype), (n,))  # noqa: E731
    integral = bool(sim.controller.integrating)
    qs = configurations(sim, points)
    b = vec(sim.plant.input_gain())
    if kind == "independent":
        M = jax.vmap(sim.plant.mass_matrix)(qs.astype(dtype)) / b[:, None]  # b^-1 M: input units
    else:
        M = jnp.broadcast_to(jnp.eye(n, dtype=dtype), (qs.shape[0], n, n))
    Bm = jnp.broadcast_to(jnp.diag(vec(B) / b), M.shape)
    T = jnp.asarray(sim.period, dtype)
    Ad, Bd = _zoh_arms(M, Bm, T)
    return _Linear(Ad, Bd, T, M, qs, vec(B) / b, kind, integral)


_zoh_arms = jax.jit(jax.vmap(zoh_arm, in_axes=(0, 0, None)))  # one compiled program per shape, not eager ops


class SampledArm(NamedTuple):
    """The linearised arm of a Simulation under ZOH at its control period, at configurations of its motion,
    with its sensor's delay and rate source: what :func:`sampled_radius` closes with gains."""

    Ad: Any  # (P, 2n, 2n)
    Bd: Any  # (P, 2n, n)
    T: float
    delay: int
    velocity: str
    rate_pole: float
    integral: bool


def sampled_arm(sim, *, points: int = 16, B=0.0) -> Optional[SampledArm]:
    """:class:`SampledArm` of ``sim`` (``None`` for a law outside the PD/PID family)."""
    lin = _linearised(sim, points, B)
    if lin is None:
        return None
    s = sim.sensor
    return SampledArm(lin.Ad, lin.Bd, float(sim.period), int(np.asarray(s.delay)), s.velocity,
                      float(np.asarray(s.rate_pole)), lin.integral)


def sampled_radius(arm: SampledArm, gains, *, gain_factor=1.0, extra_delay: int = 0):
    """Largest spectral radius of the closed sampled loop over the configurations (:func:`power_radius`)."""
    kp, kv, ki = (gain_factor * k for k in _gains(gains, arm.Bd.shape[-1], arm.integral, arm.Ad.dtype))

    def one(Ad, Bd):
        A = loop_matrix(Ad, Bd, kp, kv, ki, arm.T, delay=arm.delay + int(extra_delay),
                        velocity=arm.velocity, rate_pole=arm.rate_pole, integral=arm.integral)
        return power_radius(A)

    return jnp.max(jax.vmap(one)(arm.Ad, arm.Bd))


def loop_radius(sim, gains, *, gain_factor=1.0, extra_delay: int = 0, points: int = 16, B=0.0):
    """Largest spectral radius of ``sim``'s sampled loop over the motion's configurations, differentiable.

    With ``gain_factor`` g the gains are scaled by g, with ``extra_delay`` the
    sensor's delay grows by that many samples: ``loop_radius(sim, gains, gain_factor=2) < 1``
    and ``loop_radius(sim, gains, extra_delay=1) < 1`` are the constraints "gain
    margin >= 2" and "delay margin >= 1 sample" in a form a gradient can follow
    (:func:`power_radius`: matrix products only, so it also runs on sharded
    batches).  ``None`` for a law outside the PD/PID family.
    """
    arm = sampled_arm(sim, points=points, B=B)
    return None if arm is None else sampled_radius(arm, gains, gain_factor=gain_factor, extra_delay=extra_delay)


def loop_margins(sim, gains, *, points: int = 32, B=0.0, max_extra_delay: int = 10):
    """Worst-case margins of ``sim``'s sampled loop with ``gains`` over the configurations of its motion.

    At each of ``points`` configurations along the desired trajectory (and x0)
    the arm is linearised to M(q) q'' + B q' = b u (gravity and Coriolis terms
    dropped: they are compensated or slow against the loop), discretised
    exactly under zero-order hold at the control period (:func:`zoh_arm`), and
    closed with the per-joint PD/PID law, the sensor's delay and rate source
    (:func:`loop_matrix`); computed-torque laws close the unit-inertia outer
    loop instead.  The coupled n-joint loop is analysed, so per-joint gains
    meet the arm's real modes (with equal gains it is the decoupled joint of
    (3.4-53) at each eigenvalue of M).  ``B`` (default 0, per joint) is the
    viscous damping credited: leaving friction out is the conservative choice.
    Not modelled: quantisation and noise (no effect on a linear loop), the
    actuator's rate limit and lag, and saturation.  Returns ``None`` for a
    law outside Table 3.4-1's PD/PID family (e.g. ``digital_pid``).

    Keys (worst over the configurations): spectral_radius (max), gain_margin
    (min), lower_gain_margin (max), delay_margin (min, extra samples), and for
    comparison the continuous loop's phase_margin_deg and delay_margin_s (min,
    per joint's gains, over the modal inertias: the eigenvalues of b^-1 M(q));
    J_low, J_high: :func:`inertia_range`.
    """
    lin = _linearised(sim, points, B)
    if lin is None:
        return None
    n = sim.plant.n_joints
    kp, kv, ki = _gains(gains, n, lin.integral, lin.Ad.dtype)
    P = lin.qs.shape[0]
    tile = lambda a: jnp.broadcast_to(a, (P,) + a.shape)  # noqa: E731
    sensor = sim.sensor
    d = _margins(lin.Ad, lin.Bd, tile(kp), tile(kv), tile(ki), jnp.full(P, lin.T),
                 jnp.full(P, float(np.asarray(sensor.rate_pole)), lin.Ad.dtype), delay=int(np.asarray(sensor.delay)),
                 velocity=sensor.velocity, integral=lin.integral, max_extra_delay=int(max_extra_delay), bisections=40)
    d = dict(zip(MARGIN_KEYS, d))
    # continuous counterpart: each joint's gains on every mode's inertia (exact for equal gains)
    # the modal inertias: eigenvalues of b^-1 M(q) (similar to b^-1/2 M b^-1/2, so real), on the host
    M = np.asarray(lin.M, np.float64)
    lam = np.sort(np.linalg.eigvals(M).real, axis=-1)  # (P, n)
    c = continuous_margins(jnp.asarray(lam.reshape(-1, 1), lin.Ad.dtype),
                           jnp.broadcast_to(lin.B, (lam.size, n)), kp, kv, ki)
    if lin.kind == "independent":  # inertia_range's (J_low, J_high), from the same matrices
        lo = np.full(n, lam.min())
        hi = np.max(np.diagonal(M, axis1=-2, axis2=-1), axis=0)
    else:
        lo, hi = np.ones(n), np.ones(n)
    return {
        "J_low": lo, "J_high": hi,
        "spectral_radius": np.max(d["spectral_radius"]),
        "gain_margin": np.min(d["gain_margin"]),
        "lower_gain_margin": np.max(d["lower_gain_margin"]),
        "delay_margin": np.min(d["delay_margin"]),
        "phase_margin_deg": np.min(c["phase_margin_deg"], 0),
        "delay_margin_s": np.min(c["delay_margin_s"], 0),
    }


def required_torque(sim, points_per_second: int = 1000):
    """Peak |u| per joint the plant needs to follow the desired trajectory exactly (inverse dynamics).

    u(t) = b^-1 (M(q_d) q_d'' + N(q_d, q_d') + tau_d) on a grid over the horizon,
    in plant-input units; the initial error of x0 is not included.
    """
    steps = max(2, int(round(sim.duration * points_per_second)) + 1)
    t = jnp.linspace(0.0, sim.duration, steps)
    n = sim.plant.n_joints
    tau_d = jnp.broadcast_to(jnp.asarray(sim.tau_d, float), (n,))

    def one(t):
        ref = sim.trajectory(t)
        q, qd, qdd = (jnp.broadcast_to(a, (n,)) for a in ref)
        dist = tau_d if sim.disturbance_fn is None else tau_d + sim.disturbance_fn(t)
        return sim.plant.inverse_dynamics(q, qd, qdd, dist)

    return jnp.max(jnp.abs(jax.vmap(one)(t)), axis=0)


def feasibility(sim) -> dict:
    """Whether the actuator limits can deliver the trajectory's inverse-dynamics torque, with the numbers.

    Returns {"feasible": bool, "required": peak |u| per joint, "u_max": limit
    per joint, "headroom": u_max / required per joint}.  Infeasible means no
    gains can track the motion exactly: the tuner says so before it starts.
    """
    need = np.asarray(required_torque(sim), float)
    u_max = np.broadcast_to(np.asarray(sim.u_max, float), need.shape)
    with np.errstate(divide="ignore"):
        headroom = np.where(need > 0, u_max / np.where(need > 0, need, 1.0), np.inf)
    return {"feasible": bool(np.all(need <= u_max)), "required": need.tolist(), "u_max": u_max.tolist(),
            "headroom": headroom.tolist()}
