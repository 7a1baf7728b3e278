"""How much of the sensor's noise reaches the torque: the stationary variance of u and of its
step u_k - u_{k-1} in the linearised sampled loop, by a discrete Lyapunov equation.

The loop (:func:`~jaxarm.analysis.sampled.noisy_loop_matrix`) is z_{k+1} = A z_k + G w_{k+1},
u_k = C z_k, with w_k the white noise of sample k: position noise of variance
noise_std^2 + quantum^2/12 (an encoder's rounding error counts as noise while the joint moves:
uniform over one quantum) and, with a measured rate, rate noise of variance rate_noise_std^2.
Its stationary covariance P = A P A^T + G W G^T is the sum over k of A^k G W G^T (A^k)^T, which the
doubling iteration (Smith's method) sums 2^j terms of in j steps, with matrix products only: no
LAPACK call, traceable and differentiable.  Then

    E[u u^T]           = C P C^T
    E[du du^T]         = C (2P - A P - P A^T) C^T,  du_k = u_k - u_{k-1}

since z_k = A z_{k-1} + G w_k with w_k independent of z_{k-1}.  The variance grows without bound
as the spectral radius nears 1 and does not exist beyond it: an unstable loop gets inf.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxarm.analysis.sampled import noisy_loop_matrix

DOUBLINGS = 48  # sums 2^48 terms of the series: enough for a spectral radius up to 1 - 1e-12


class NoiseGain(NamedTuple):
    """Stationary torque statistics of a noise-driven loop, per joint."""

    u_rms: jax.Array  # (n,) RMS of the law's torque
    du_rms: jax.Array  # (n,) RMS of its change per control sample
    u_cov: jax.Array  # (n, n)
    du_cov: jax.Array  # (n, n)


def stationary_covariance(A, Q, doublings: int = DOUBLINGS):
    """P = sum_k A^k Q (A^k)^T, the solution of P = A P A^T + Q for a stable A, by doubling:
    P <- P + A P A^T, A <- A^2.  inf where A is not stable (spectral radius >= 1)."""
    def step(_, carry):
        P, Ak = carry
        return P + Ak @ P @ Ak.T, Ak @ Ak

    P, Ak = jax.lax.fori_loop(0, doublings, step, (Q, A))
    # A^(2^doublings) is ~0 for a stable loop; a loop that is not stable grows it (or has overflowed)
    settled = jnp.all(jnp.isfinite(Ak)) & (jnp.max(jnp.abs(Ak)) < 1e-3) & jnp.all(jnp.isfinite(P))
    return jnp.where(settled, P, jnp.inf)


def noise_gain(Ad, Bd, kp, kv, ki, T, *, noise_std=0.0, rate_noise_std=0.0, quantum=0.0, delay=0,
               velocity="measured", rate_pole=0.0, integral=True, line=None) -> NoiseGain:
    """The stationary RMS of the torque and of its step per sample that the sensor's noise causes in the
    sampled loop of the plant (Ad, Bd) (:func:`~jaxarm.analysis.sampled.zoh_arm` of the arm linearised
    about a configuration, or :func:`~jaxarm.analysis.sampled.zoh_joint` of one joint) under the law
    of :func:`~jaxarm.analysis.sampled.loop_matrix`.  Noise levels are scalars or per joint; the gain
    per unit of noise is the result at ``noise_std=1``.  Linear in the noise's standard deviation;
    saturation is not modelled (the loop is the linear one)."""
    Ad, Bd = jnp.asarray(Ad), jnp.asarray(Bd)
    n = Bd.shape[-1]
    dtype = Ad.dtype
    A, C, G = noisy_loop_matrix(Ad, Bd, kp, kv, ki, T, delay=delay, velocity=velocity, rate_pole=rate_pole,
                                integral=integral, line=line)
    vec = lambda v: jnp.broadcast_to(jnp.asarray(v, dtype), (n,))  # noqa: E731
    q_var = vec(noise_std) ** 2 + vec(quantum) ** 2 / 12.0
    r_var = vec(rate_noise_std) ** 2 if velocity == "measured" else jnp.zeros(n, dtype)
    W = jnp.diag(jnp.concatenate([q_var, r_var]))
    P = stationary_covariance(A, G @ W @ G.T)
    stable = jnp.all(jnp.isfinite(P))
    P = jnp.where(stable, P, 0.0)  # (inf times the zeros of C would be NaN)
    AP = A @ P
    u_cov = jnp.where(stable, C @ P @ C.T, jnp.inf)
    du_cov = jnp.where(stable, C @ (2 * P - AP - AP.T) @ C.T, jnp.inf)
    rms = lambda S: jnp.sqrt(jnp.maximum(jnp.diagonal(S), 0.0))  # noqa: E731
    return NoiseGain(rms(u_cov), rms(du_cov), u_cov, du_cov)
