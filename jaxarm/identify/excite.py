"""Excitation trajectories for identification: a finite Fourier series per joint (Swevers, Ganseman,
Tukel, De Schutter and Van Brussel, 1997) whose coefficients minimise the condition number of the
identification regressor, keeping the joints' position, velocity and torque limits.

Joint j moves as

    q_j(t) = q0_j + sum_{l=1..H} a_jl / (w l) sin(w l t) - b_jl / (w l) (cos(w l t) - 1),

w = 2 pi / period, so q(0) = q0 (the home pose) and the motion repeats every period; the first
harmonic's coefficients are set by the others so that q'(0) = q''(0) = 0: the arm starts from rest
at home and passes through it at rest every period.  The
regressor Y(q, q', q'') (tau = Y pi, linear in the parameters pi of
:mod:`jaxarm.identify.model`) is the Jacobian of the nominal arm's inverse dynamics in pi, exact
because the dynamics are linear in pi.  Stacked over ``samples`` points of a period and scaled by
each parameter's magnitude, its condition number over the combinations the motion can determine
at all (the rank found on a random series) is minimised by Adam, with squared-hinge penalties on
the limits.  The limits are then enforced, not only penalised: the series is scaled about q0 by the
largest factor in (0, 1] that keeps every limit on a grid ten times finer, and refused if none
does.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxarm.identify.model import Spec, initial_theta, layout, physical, regressor, scales
from jaxarm.plants.serial import SerialArm


class Limits(NamedTuple):
    """Per joint (n,): position range, speed and torque limits (inf where none)."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


class Design(NamedTuple):
    """A designed excitation and how it does."""

    q0: np.ndarray  # (n,) the start pose
    a: np.ndarray  # (n, H) sine-velocity coefficients, rad/s
    b: np.ndarray  # (n, H) cosine-velocity coefficients, rad/s
    period: float
    condition: float  # of the scaled regressor over the rank combinations, after the design
    condition_initial: float  # of the random series the design started from
    rank: int  # combinations the motion determines
    scale: float  # the factor in (0, 1] the optimised series was scaled by to keep the limits
    peak: dict  # per joint: the largest position excursion, speed and torque over the period


def series(a, b, q0, period, t):
    """q, q', q'' (len(t), n) of the Fourier series at times ``t``."""
    H = a.shape[1]
    w = 2 * math.pi / period
    l = jnp.arange(1, H + 1, dtype=jnp.result_type(a, float))
    wl = w * l  # (H,)
    s, c = jnp.sin(t[:, None] * wl), jnp.cos(t[:, None] * wl)  # (N, H)
    q = q0 + s @ (a / wl).T - (c - 1) @ (b / wl).T
    qd = c @ a.T + s @ b.T
    qdd = -(s * wl) @ a.T + (c * wl) @ b.T
    return q, qd, qdd


def _condition_terms(W, rank):
    lam = jnp.linalg.eigvalsh(W.T @ W)[::-1]  # singular values squared, largest first
    return 0.5 * (jnp.log(lam[0]) - jnp.log(jnp.maximum(lam[rank - 1], 1e-300)))


def design(arm: SerialArm, limits: Limits, q0, *, period: float = 10.0, harmonics: int = 5, samples: int = 200,
           steps: int = 400, lr: float = 0.05, seed: int = 0, spec: Spec = Spec(joints=("fv", "armature")),
           rank_rtol: float = 1e-10) -> Design:
    """An excitation of ``arm`` from ``q0`` within ``limits``; see the module docstring.  ``spec``: the
    parameters the excitation is for (Coulomb friction's sign function has no useful regressor column)."""
    import optax

    n = arm.n_joints
    q0 = np.asarray(q0, float)
    lim = Limits(*(np.broadcast_to(np.asarray(v, float), (n,)) for v in limits))
    if q0.shape != (n,):
        raise ValueError(f"q0: {n} joint positions, got shape {q0.shape}")
    if np.any(q0 <= lim.lower) or np.any(q0 >= lim.upper):
        raise ValueError(f"q0 {q0.tolist()} must lie strictly inside the position limits "
                         f"[{lim.lower.tolist()}, {lim.upper.tolist()}]")
    if not (0 < period < math.inf and 2 <= harmonics <= 50 and 10 <= samples <= 10**5 and 1 <= steps <= 10**5):
        raise ValueError("period must be in (0, inf) s, harmonics in [2, 50], samples in [10, 100000], steps in "
                         f"[1, 100000] (got {period}, {harmonics}, {samples}, {steps})")
    g0 = np.asarray(arm.gravity(jnp.asarray(q0)))
    if np.any(np.abs(g0) >= lim.effort):
        raise ValueError(f"q0: holding it takes {np.abs(g0).tolist()} N m, beyond the effort limits "
                         f"{lim.effort.tolist()}")
    arm, _ = physical(arm)  # the regressor's scales from a physical body (the PUMA table's link 3 is not one)
    lay = layout(arm, spec, "linear")
    pi_nom = initial_theta(arm, lay)
    colscale = jnp.asarray(scales(arm, lay, pi_nom))
    t = jnp.linspace(0.0, period, samples, endpoint=False)
    w = 2 * math.pi / period
    speed = np.where(np.isfinite(lim.velocity), lim.velocity, 1.0)
    span = np.minimum(q0 - lim.lower, lim.upper - q0)
    span = np.where(np.isfinite(span), span, 1.0)
    reach = np.minimum(speed, span * w)  # a coefficient of this size moves a joint by about its span at l = 1
    rng = np.random.default_rng(seed)
    x0 = jnp.asarray(rng.normal(scale=0.3, size=(2, n, harmonics)) * reach[None, :, None] / np.sqrt(harmonics))

    def motion(x, tt):
        return series(*_at_rest(x), jnp.asarray(q0), period, tt)

    def condition(x):
        q, qd, qdd = motion(x, t)
        return regressor(arm, lay, jnp.asarray(pi_nom), q, qd, qdd) * colscale

    W0 = np.asarray(condition(x0))
    sv = np.linalg.svd(W0, compute_uv=False)
    rank = int(np.sum(sv > math.sqrt(rank_rtol) * sv[0]))
    fin = {k: jnp.asarray(np.where(np.isfinite(v), v, 1e30)) for k, v in lim._asdict().items()}

    def penalty(x):
        q, qd, qdd = motion(x, t)
        tau = jax.vmap(arm.inverse_dynamics)(q, qd, qdd)
        hinge = lambda v, m: jnp.sum(jnp.maximum(v / m - 0.9, 0.0) ** 2)  # noqa: E731  (90 %: room for the grid)
        over = (hinge(q - jnp.asarray(q0), fin["upper"] - jnp.asarray(q0))
                + hinge(jnp.asarray(q0) - q, jnp.asarray(q0) - fin["lower"])
                + hinge(jnp.abs(qd), fin["velocity"]) + hinge(jnp.abs(tau), fin["effort"]))
        return over

    def loss(x):
        return _condition_terms(condition(x), rank) + 100.0 * penalty(x)

    opt = optax.adam(lr * float(np.mean(reach)))
    step_fn = jax.jit(lambda x, s: _step(loss, opt, x, s))
    x, state = x0, opt.init(x0)
    for _ in range(steps):
        x, state = step_fn(x, state)
    fine = jnp.linspace(0.0, period, 10 * samples, endpoint=False)

    def keeps(f):
        q, qd, qdd = motion(x * f, fine)
        tau = np.asarray(jax.vmap(arm.inverse_dynamics)(q, qd, qdd))
        q, qd = np.asarray(q), np.asarray(qd)
        ok = (np.all(q > lim.lower) and np.all(q < lim.upper) and np.all(np.abs(qd) <= lim.velocity)
              and np.all(np.abs(tau) <= lim.effort))
        return ok, (q, qd, tau)

    f = 1.0
    ok, (q, qd, tau) = keeps(1.0)
    if not ok:  # the largest scale that keeps every limit, by bisection; keeps(0) holds (q0 checked above)
        lo, hi, (q, qd, tau) = 0.0, 1.0, keeps(0.0)[1]
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            ok, traces = keeps(mid)
            if ok:
                lo, (q, qd, tau) = mid, traces
            else:
                hi = mid
        f = lo
        if f <= 1e-3:
            raise ValueError("no excitation about q0 keeps the limits; move q0 away from them")
    x = x * f
    cond = float(np.exp(_condition_terms(condition(x), rank)))
    peak = {"position_excursion": np.max(np.abs(q - q0), 0).tolist(), "speed": np.max(np.abs(qd), 0).tolist(),
            "torque": np.max(np.abs(tau), 0).tolist()}
    a, b = _at_rest(x)
    return Design(q0, np.asarray(a), np.asarray(b), float(period), cond,
                  float(np.exp(_condition_terms(jnp.asarray(W0), rank))), rank, float(f), peak)


def _at_rest(x):
    """(a, b) of the free coefficients x (2, n, H), the first harmonic's replaced so that q'(0) = sum_l a_l = 0
    and q''(0) = w sum_l l b_l = 0."""
    a, b = x[0], x[1]
    l = jnp.arange(1, a.shape[1] + 1, dtype=a.dtype)
    return (a.at[:, 0].set(-jnp.sum(a[:, 1:], axis=1)),
            b.at[:, 0].set(-jnp.sum(l[1:] * b[:, 1:], axis=1)))


def _step(loss, opt, x, state):
    import optax

    g = jax.grad(loss)(x)
    updates, state = opt.update(g, state, x)
    return optax.apply_updates(x, updates), state
