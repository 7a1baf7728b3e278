"""The sampled joint loop: the decoupled joint (or the linearised arm) under zero-order hold at the
control period T, closed by PD/PID with measurement delay and a rate estimate, and its margins.

Loop matrices are built by JAX; the margins' eigenvalues are found on the host
(:func:`jaxarm.linalg.host_radius`), never by a LAPACK call inside a compiled program.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxarm.analysis.memo import memoised
from jaxarm.linalg import expm, host_radius, lu_solve
from jaxarm.sensors import VELOCITY_SOURCES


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
    return _loop(Ad, Bd, kp, kv, ki, T, delay=delay, velocity=velocity, rate_pole=rate_pole, integral=integral,
                 line=line)[0]


def noisy_loop_matrix(Ad, Bd, kp, kv, ki, T, *, delay=0, velocity="measured", rate_pole=0.0, integral=True,
                      line=None):
    """(A, C, G) of the loop of :func:`loop_matrix` driven by measurement noise: z_{k+1} = A z_k + G w_{k+1},
    u_k = C z_k, where z is :func:`loop_matrix`'s state followed by two blocks of n holding the noise of the
    current sample, w_k = (position noise, rate noise), white, added to what the law measures (and to what
    the rate filter stores as its last position).  The noise enters the sensor before its delay line, so
    the law sees that of sample k - delay: for white noise, the same statistics."""
    return _loop(Ad, Bd, kp, kv, ki, T, delay=delay, velocity=velocity, rate_pole=rate_pole, integral=integral,
                 line=line, noise=True)


def broken_loop_matrix(Ad, Bd, kp, kv, ki, T, *, delay=0, velocity="measured", rate_pole=0.0, integral=True,
                       line=None):
    """(A, B, C) of the loop of :func:`loop_matrix` broken at the plant's input: z_{k+1} = A z_k + B v_k,
    u_k = C z_k, where v is what the plant receives and u what the law commands; closing it (v = u) gives
    ``loop_matrix`` = A + B C.  The loop transfer at the plant input, in the negative-feedback convention
    (sensitivity S = (I + L)^-1), is L(z) = -C (zI - A)^-1 B (:mod:`jaxarm.analysis.disk`)."""
    A, C = _loop(Ad, Bd, kp, kv, ki, T, delay=delay, velocity=velocity, rate_pole=rate_pole, integral=integral,
                 line=line, broken=True)
    n = Bd.shape[-1]
    B = jnp.zeros((A.shape[0], n), A.dtype).at[:2 * n].set(jnp.asarray(Bd, A.dtype))
    return A, B, C


def _layout(line, velocity, integral, noise=False):
    """The loop state's blocks of n: q 0, q' 1, the integral b_eps, line slot j (1..line) at b_line + 2(j-1)
    (position) and + 1 (rate), the rate filter's last position and rate at b_filt, + 1, the noise at
    b_noise, + 1; and the number of blocks."""
    b_eps, b_line = 2, 2 + int(integral)
    b_filt = b_line + 2 * line
    b_noise = b_filt + (2 if velocity == "difference" else 0)
    return b_eps, b_line, b_filt, b_noise, b_noise + (2 if noise else 0)


def position_blocks(delay, velocity, integral):
    """The blocks of :func:`loop_matrix`'s state that hold a position (the arm's, each delay-line slot's, the
    rate filter's last one): an arm at rest at q = c has c in each of them."""
    line = _check_loop(delay, velocity)
    _, b_line, b_filt, _, blocks = _layout(line, velocity, integral)
    return [0] + [b_line + 2 * j for j in range(line)] + ([b_filt] if velocity == "difference" else []), blocks


def _loop(Ad, Bd, kp, kv, ki, T, *, delay, velocity, rate_pole, integral, line, noise=False, broken=False):
    if line is None:
        line = _check_loop(delay, velocity)
    elif velocity not in VELOCITY_SOURCES:
        raise ValueError(f"velocity must be one of {VELOCITY_SOURCES} (got {velocity!r})")
    Ad, Bd = jnp.asarray(Ad), jnp.asarray(Bd)
    n = Bd.shape[-1]
    dtype = Ad.dtype
    b_eps, b_line, b_filt, b_noise, blocks = _layout(line, velocity, integral, noise)
    eye = jnp.eye(n, dtype=dtype)
    E = lambda b: jnp.kron(jax.nn.one_hot(b, blocks, dtype=dtype)[None, :], eye)  # (n, blocks n) selector
    th, om = E(0), E(1)
    if line == 0:
        m_th, m_om = th, om
    else:
        tap = jnp.where(delay == 0, 0, b_line + 2 * (jnp.asarray(delay) - 1))
        m_th, m_om = E(tap), E(tap + 1)
    if noise:  # what the law measures: the delayed sample plus that sample's noise
        m_th, m_om = m_th + E(b_noise), m_om + E(b_noise + 1)
    if velocity == "difference":
        r = rate_pole * E(b_filt + 1) + (1 - rate_pole) / T * (m_th - E(b_filt))
    else:
        r = m_om
    kp, kv, ki = (jnp.broadcast_to(jnp.asarray(k, dtype), (n,))[:, None] for k in (kp, kv, ki))
    u = -kp * m_th - kv * r  # regulation about 0: e = -q
    if integral:
        u = u + ki * E(b_eps)
    x = jnp.concatenate([th, om])
    rows = [Ad @ x if broken else Ad @ x + Bd @ u]
    if integral:
        rows.append(E(b_eps) - T * m_th)
    for j in range(line):
        rows.append(x if j == 0 else jnp.concatenate([E(b_line + 2 * (j - 1)), E(b_line + 2 * (j - 1) + 1)]))
    if velocity == "difference":
        rows += [m_th, r]
    if not noise:
        return jnp.concatenate(rows), u
    rows += [jnp.zeros((2 * n, blocks * n), dtype)]  # the next sample's noise comes in through G
    G = jnp.concatenate([jnp.zeros(((blocks - 2) * n, 2 * n), dtype), jnp.eye(2 * n, dtype=dtype)])
    return jnp.concatenate(rows), u, G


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


@memoised(32)  # a scenario with the nominal linear loop (noise, quantisation) reports the nominal's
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


