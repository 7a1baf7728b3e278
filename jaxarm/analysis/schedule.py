"""Whether a loop whose gains and inertia vary along the motion is stable: the frozen loops at many
configurations, and what their variation adds.

Margins at frozen configurations do not prove a time-varying loop stable.  :func:`schedule_check`
gives three things for a Simulation and its law's parameters (a gain schedule's, or constant gains,
whose loop varies with the inertia too):

1. the frozen loop's margins (:func:`~jaxarm.analysis.loop_margins`) at ``points`` configurations of
   the motion and on a grid over the workspace;
2. the rate of variation against the margins: each gain's d log k / dt = W dphi/dq q' along the
   motion (:func:`jaxarm.schedule.log_gain_rates`), and how far the gains drift while the loop settles:
   the factor exp(max rate x L T) over a window of L samples in which every frozen loop decays to 5 %
   (rho_max^L <= 0.05), to be set against the frozen gain margin;
3. the linearised, time-varying sampled loop z_{k+1} = A_k z_k along the motion, at every control
   sample, simulated (its transition matrices Phi(k, j) = A_{k-1} ... A_j):

   - ``window_gain``: max over window starts j (every L/4 samples) of |Phi(j + L, j)| in the state
     coordinates that balance the first frozen loop (S = P_0^1/2, below).  Below 1, every window
     contracts, so the loop is exponentially stable along this motion whatever its gains and inertia
     do within it, the confirmation the frozen margins cannot give;
   - ``transition_peak`` and ``transition_final``: max_k |Phi(k, 0)| and |Phi(N, 0)|;
   - ``eta``, a sufficient condition that needs no simulation and is conservative: with P_k the
     solution of A_k^T P_k A_k - P_k = -I, V_k = z^T P_k z satisfies
         V_{k+1}(z_{k+1}) - V_k(z_k) = -|z_k|^2 + z_k^T A_k^T (P_{k+1} - P_k) A_k z_k,
     so eta = max_k |A_k|^2 |P_{k+1} - P_k| < 1 (spectral norms, in the better of the plain and the
     balanced coordinates) proves the loop stable while it varies.  P_k is found every ``stride``
     samples, its change per sample taken as the change over the stride divided by it.

The linearisation is that of :func:`~jaxarm.analysis.loop_margins`: gravity and Coriolis terms
dropped, no saturation, the arm's inertia at the desired configuration q_d(t_k).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxarm.analysis.noise import stationary_covariance
from jaxarm.analysis.sampled import loop_matrix

MAX_LYAPUNOV = 2000  # Lyapunov solutions along the motion, at most (the stride grows past it)
MAX_GRID = 1024  # workspace configurations, at most (a random sample of the grid past it)


def workspace_grid(n: int, grid: int = 9, *, first: float = 0.0, lo=-np.pi, hi=np.pi, seed: int = 0) -> np.ndarray:
    """Configurations (P, n) over the workspace: every joint but the first (which the inertia of a fixed-base
    serial arm never depends on, held at ``first``) on ``grid`` points over [lo, hi]; a seeded random
    sample of :data:`MAX_GRID` of them where the full grid is larger."""
    if isinstance(grid, bool) or int(grid) != grid or grid < 2:
        raise ValueError(f"grid must be a whole number >= 2 (got {grid!r})")
    axes = [np.linspace(lo, hi, int(grid))] * (n - 1)
    if n == 1:
        return np.array([[first]])
    size = int(grid) ** (n - 1)
    if size <= MAX_GRID:
        mesh = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, n - 1)
    else:
        rng = np.random.default_rng(seed)
        mesh = np.stack([rng.choice(a, MAX_GRID) for a in axes], -1)
    return np.concatenate([np.full((mesh.shape[0], 1), first), mesh], axis=1)


@functools.partial(jax.jit, static_argnames=("delay", "velocity", "integral"))
def _closed(Ad, Bd, kp, kv, ki, T, rate_pole, *, delay, velocity, integral):
    return jax.vmap(lambda A, B, p, v, i: loop_matrix(A, B, p, v, i, T, delay=delay, velocity=velocity,
                                                      rate_pole=rate_pole, integral=integral))(Ad, Bd, kp, kv, ki)


@jax.jit
def _transition(A):
    """max_k |Phi(k, 0)| and |Phi(N, 0)| of z_{k+1} = A_k z_k, by a scan that keeps the product normalised."""
    def step(carry, Ak):
        Phi, log_scale, peak = carry
        Phi = Ak @ Phi
        s = jnp.linalg.norm(Phi, ord="fro")
        Phi = Phi / s
        log_scale = log_scale + jnp.log(s)
        return (Phi, log_scale, jnp.maximum(peak, log_scale + jnp.log(_norm2(Phi)))), None

    eye = jnp.eye(A.shape[-1], dtype=A.dtype)
    (Phi, log_scale, peak), _ = jax.lax.scan(step, (eye, jnp.zeros((), A.dtype), jnp.zeros((), A.dtype)), A)
    return jnp.exp(peak), jnp.exp(log_scale + jnp.log(_norm2(Phi)))


@functools.partial(jax.jit, static_argnames=("L", "every"))
def _windows(A, S, Sinv, *, L, every):
    """|S Phi(j + L, j) S^-1| for window starts j = 0, every, 2 every, ... with j + L <= N."""
    starts = jnp.arange(0, A.shape[0] - L + 1, every)

    def one(j):
        def step(Phi, i):
            return A[j + i] @ Phi, None

        Phi, _ = jax.lax.scan(step, jnp.eye(A.shape[-1], dtype=A.dtype), jnp.arange(L))
        return _norm2(S @ Phi @ Sinv)

    return jax.lax.map(one, starts)


def _norm2(X, iterations: int = 60):
    """Spectral norm by power iteration on X^T X (matrix products only)."""
    v = jnp.ones(X.shape[-1], X.dtype) / jnp.sqrt(X.shape[-1])
    G = X.T @ X

    def body(_, v):
        w = G @ v
        return w / jnp.maximum(jnp.linalg.norm(w), 1e-300)

    v = jax.lax.fori_loop(0, iterations, body, v)
    return jnp.sqrt(jnp.maximum(v @ G @ v, 0.0))


@jax.jit
def _lyapunov(A):
    """P_k of A_k^T P_k A_k - P_k = -I at each k, and |A_k| (spectral)."""
    eye = jnp.eye(A.shape[-1], dtype=A.dtype)
    P = jax.vmap(lambda a: stationary_covariance(a.T, eye))(A)
    return P, jax.vmap(_norm2)(A)


def _balance(A0):
    """S = P^1/2 and S^-1 of the frozen loop A0's P (A0^T P A0 - P = -I); None if A0 is not stable."""
    P0 = np.asarray(_lyapunov(jnp.asarray(A0[None]))[0][0], float)
    if not np.all(np.isfinite(P0)):
        return None
    w, V = np.linalg.eigh((P0 + P0.T) / 2)
    return (V * np.sqrt(w)) @ V.T, (V / np.sqrt(w)) @ V.T


def _eta(A, stride, balance):
    """min over state coordinates z' = S z (fixed S: any gives a valid bound) of max_k |A'_k|^2 |P'_{k+1} - P'_k|
    per sample; S: the identity, and ``balance`` (the first frozen loop's P^1/2)."""
    best = np.inf
    for At in [A] + ([] if balance is None else [balance[0] @ A @ balance[1]]):
        P, normA = (np.asarray(x, float) for x in _lyapunov(jnp.asarray(At)))
        if not np.all(np.isfinite(P)):
            return np.inf
        if P.shape[0] < 2:
            return 0.0
        dP = np.linalg.norm(np.diff(P, axis=0), ord=2, axis=(1, 2)) / stride
        best = min(best, float(np.max(normA[:-1] ** 2 * dP)))
    return best


def schedule_check(sim, params, *, points: int = 64, grid: int = 9, B=0.0, disk_on_grid: bool = False) -> dict:
    """The stability of ``sim``'s loop with the law's parameters ``params`` over its motion and workspace.

    Returns (None for a law without a linear-loop model):

    motion               :func:`~jaxarm.analysis.loop_margins` at ``points`` configurations of the motion (>= 64)
    workspace            the same (without disk margins unless ``disk_on_grid``) on :func:`workspace_grid`
    configurations       how many configurations each covered
    log_gain_rate        per gain (kp, kv, ki) and joint, max |d log k / dt| along the motion, 1/s (0: constant)
    settling_window      L, samples: every frozen loop decays to 5 % in L samples
    gain_drift           exp(max rate x L T): the largest factor a gain changes by within one window (compare
                         the frozen gain margin)
    window_gain          max_j |Phi(j + L, j)| in balanced coordinates (< 1: every window contracts)
    eta                  max |A_k|^2 |P_{k+1} - P_k| along the motion (< 1: stable, without simulation)
    lyapunov_stride      samples between the Lyapunov solutions
    transition_peak      max_k |Phi(k, 0)| of the linear time-varying loop over the motion
    transition_final     |Phi(N, 0)| at its end (<< 1: the loop forgets its initial state)
    stable               every frozen loop stable and window_gain < 1
    """
    from jaxarm.analysis.simulation import _lin_gains, _linearised, loop_margins
    from jaxarm.schedule import log_gain_rates, schedule_of

    if isinstance(points, bool) or int(points) != points or points < 64:
        raise ValueError(f"points must be a whole number >= 64 (got {points!r})")
    motion = loop_margins(sim, params, points=int(points), B=B)
    if motion is None:
        return None
    n = sim.plant.n_joints
    q0 = float(np.asarray(sim.trajectory(0.0).q * np.ones(n))[0])
    qs_grid = workspace_grid(n, grid, first=q0)
    workspace = loop_margins(sim, params, at=qs_grid, B=B, disk=bool(disk_on_grid))
    # along the motion, at every control sample
    T = float(sim.period)
    N = max(2, int(round(float(sim.duration) / T)))
    t = np.arange(N) * T
    refs = jax.vmap(sim.trajectory)(jnp.asarray(t))
    qd = np.broadcast_to(np.asarray(refs.q, float), (N, n))
    qdot = np.broadcast_to(np.asarray(refs.qdot, float), (N, n))
    lin = _linearised(sim, None, B, at=qd)
    kp, kv, ki = _lin_gains(sim, lin, params)
    s = sim.sensor
    A = _closed(lin.Ad, lin.Bd, kp, kv, ki, lin.T, jnp.asarray(float(np.asarray(s.rate_pole)), lin.Ad.dtype),
                delay=int(np.asarray(s.delay)), velocity=s.velocity, integral=lin.integral)
    peak, final = (float(x) for x in _transition(A))
    stride = max(1, -(-N // MAX_LYAPUNOV))
    balance = _balance(np.asarray(A[0], float))
    eta = _eta(np.asarray(A[::stride], float), stride, balance)
    rho = float(max(motion["spectral_radius"], workspace["spectral_radius"]))
    L = int(np.clip(np.ceil(np.log(0.05) / np.log(rho)) if 0 < rho < 1 else N // 2, 8, max(8, N // 2)))
    L = min(L, N)
    if balance is None or not rho < 1:
        window = np.inf
    else:
        S, Sinv = (jnp.asarray(x, A.dtype) for x in balance)
        window = float(np.max(np.asarray(_windows(A, S, Sinv, L=L, every=max(1, L // 4)))))
    schedule = schedule_of(params)
    basis = getattr(sim.controller, "basis", None)
    if schedule is not None and basis is not None:
        rates = jax.vmap(lambda q, v: log_gain_rates(basis, schedule, q, v))(jnp.asarray(qd), jnp.asarray(qdot))
        rate = {k: np.max(np.abs(np.asarray(getattr(rates, k), float)), axis=0).tolist() for k in ("kp", "kv", "ki")}
    else:
        rate = {k: [0.0] * n for k in ("kp", "kv", "ki")}
    frozen = motion["spectral_radius"] < 1 and workspace["spectral_radius"] < 1
    drift = float(np.exp(max(max(v) for v in rate.values()) * L * T))
    return {"motion": motion, "workspace": workspace,
            "configurations": {"motion": int(points) + (sim.x0 is not None), "workspace": int(qs_grid.shape[0])},
            "log_gain_rate": rate, "settling_window": L, "gain_drift": drift,
            "window_gain": window, "eta": eta, "lyapunov_stride": stride, "transition_peak": peak,
            "transition_final": final, "stable": bool(frozen and window < 1)}
