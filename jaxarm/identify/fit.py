"""Identification: the arm's parameters that make the simulated arm, driven by the logged torques, move
as the log says, by multiple shooting and Gauss-Newton (Levenberg-Marquardt) through the rollout.

Each log is cut into segments of ``segment`` seconds.  Every segment starts from a state of its own,
a free variable (its initial guess: the measured position, and the logged velocity or a zero-phase
filtered difference of the positions); the arm is simulated over the segment by the same rollout as
everything else, under the logged torques held over each sample (a law that replays them); the
residuals are the predicted minus the measured positions, and the mismatch between a segment's end
and the next one's start.  A drifting open-loop prediction therefore never makes the fit ill-posed.

A payload on the last link is told from the link by logs taken with and without it (``payload_logs``):
its ten inertial parameters are fitted besides, its pseudo-inertia added to the link's in the segments of
the logs that carried it (a traced 0/1 per segment, so one program serves both kinds).

The fit starts from inverse-dynamics least squares on filtered accelerations
(:func:`inverse_dynamics_guess`; biased, so a start only, and kept only where it predicts the log
better than the nominal arm) or from the nominal arm.

The measurement delay is a whole number of samples, found by fitting each candidate and keeping the
lowest residual.  Standard errors come from the Gauss-Newton approximation of the covariance,
sigma^2 (J^T J)^-1 (sigma^2: the residual variance), mapped to the linear parameters.  Which linear
parameters the data determine is read from the information matrix with the segment states
eliminated: an eigenvalue below ``rank_rtol`` of the largest (after scaling by the nominal
magnitudes) is a direction the data do not see, and a parameter with a component of more than 0.1
along those directions is reported as not identifiable.  A weak pull toward the nominal model
(``prior``, in units of each parameter's scale) keeps those directions where the nominal model put
them.
"""

from __future__ import annotations

import functools
import math
import time
from typing import NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxarm.controllers import Controller
from jaxarm.identify.guess import inverse_dynamics_guess, zero_phase_rate
from jaxarm.identify.lm import cost_of, levenberg_marquardt, solve_spd
from jaxarm.identify.logs import Log, prefix
from jaxarm.identify.model import (Spec, arm_of, consistent, initial_theta, layout, linear_of, nearest_consistent,
                                  payload_in_joint_frame, physical, payload_in_tool_frame, scales, theta_of_linear)
from jaxarm.identify.uncertainty import combinations, failure
from jaxarm.plants.serial import SerialArm
from jaxarm.programs import persistent
from jaxarm.rollout import rollout
from jaxarm.simulation import Simulation
from jaxarm.trajectory import SetPoint


def _replay_step(table, state, plant, obs, ref, dt):
    k = jnp.clip(jnp.round(obs.t / dt).astype(jnp.int32), 0, table.shape[0] - 1)
    return table[k], state


REPLAY = Controller(lambda n, dtype: (), _replay_step, "replay")  # the logged torques, held over each sample
NO_REFERENCE = SetPoint((0.0,), (0.0,))  # the replay reads no reference; one joint's broadcasts to any arm


class Segments(NamedTuple):
    """Every log cut into segments of L samples, the arrays stacked: (S, L, n) torques, (S, L, n) measured
    positions, (S, 2n) initial guesses of the start states, and which segment follows which."""

    tau: np.ndarray
    q: np.ndarray
    x0: np.ndarray
    follows: np.ndarray  # (S,) bool: segment s starts where segment s - 1 ends (same log)
    T: float
    commanded: bool
    payload: Optional[np.ndarray] = None  # (S,) 1.0 where the segment's log carried the payload, else 0.0


def cut(logs: Sequence[Log], L: int, delay: int, carried: Optional[Sequence[bool]] = None,
        T: Optional[float] = None) -> Segments:
    """Segments of ``L`` samples; the position measured at sample k + delay is the arm's at k.  ``carried``:
    per log, whether it was taken with the payload; ``T``: the sampling period (default the first log's).  The
    period is a static argument of the compiled segment programs, so a part of a log is cut with the whole
    log's period (a median over fewer samples can differ in its last bit, and would trace them again)."""
    T = logs[0].T if T is None else float(T)
    taus, qs, x0s, follows, flags = [], [], [], [], []
    carried = [False] * len(logs) if carried is None else list(carried)
    for log, loaded in zip(logs, carried):
        if abs(log.T - T) > 1e-6 * T:
            raise ValueError(f"{log.path}: sampled every {log.T:g} s, the first log every {T:g} s; identify logs "
                             "of one rate together")
        qdot = log.qdot if log.qdot is not None else zero_phase_rate(log.q, T)
        N = log.samples - delay
        S = N // L
        if S < 1:
            raise ValueError(f"{log.path}: {log.samples} samples leave no segment of {L} after a delay of {delay}")
        for s in range(S):
            k = s * L
            taus.append(log.tau[k:k + L])
            qs.append(log.q[k + delay:k + delay + L])
            x0s.append(np.concatenate([log.q[k + delay], qdot[k + delay]]))
            follows.append(s > 0)
            flags.append(float(loaded))
    return Segments(np.stack(taus), np.stack(qs), np.stack(x0s), np.asarray(follows), T,
                    logs[0].torque == "commanded", np.asarray(flags))


class Fit(NamedTuple):
    """The identified arm and what the data say about it."""

    arm: SerialArm
    names: tuple  # the linear parameters
    estimate: np.ndarray  # their values
    stderr: np.ndarray  # their standard errors
    nominal: np.ndarray  # the nominal model's
    identifiable: np.ndarray  # bool: determined by the data
    rank: int  # how many combinations the data determine
    delay: int  # samples
    rms: np.ndarray  # per joint, of the position residuals, rad
    rss_by_delay: dict  # candidate delay: the residual sum of squares it was last ranked by (delay search: _screen)
    iterations: int
    sigma: float  # the residual standard deviation
    measured: np.ndarray  # (S, L, n) the segments' measured positions
    predicted: np.ndarray  # (S, L, n) the identified arm's, from the fitted segment starts
    T: float  # the sampling period
    information: np.ndarray  # eigenvalues of the scaled information matrix, largest first (rank: those kept)
    initial: Optional[dict] = None  # the start of the fit at the chosen delay: method, and every candidate's cost
    payload: Optional[dict] = None  # where a payload was fitted: its mass, centre and inertia in the tool frame
    loaded: Optional[SerialArm] = None  # the identified arm carrying it
    projections: tuple = ()  # the nominal links that were not physical bodies (model.Projection), as the fit took them
    unseen: Optional[np.ndarray] = None  # per parameter, the norm of its component the data do not see (> 0.1: not identifiable)
    combinations: tuple = ()  # what the data determine: dicts of terms, text, estimate, stderr (see combinations())
    failed: Optional[str] = None  # why the fit is not a model of the arm (its residual far above the noise), or None
    times: Optional[dict] = None  # seconds by stage: delay_search_s (where several delays), fit_s, covariance_s
    stderr_data: Optional[np.ndarray] = None  # the data's share of stderr alone (stderr adds the prior's), NaN where
    # not identifiable
    delay_search: Optional[dict] = None  # where several delays: the costs on the prefix, and on the whole logs of those
    # the prefix did not tell apart (none where it did)


def _segment(theta, x0, tau, loaded, base, u_max, lay, T, commanded):
    """The identified arm's positions over one segment from ``x0`` under ``tau`` (L, n), and its final state;
    ``loaded``: 1.0 where the segment's log carried the payload."""
    L = tau.shape[0]
    plant = arm_of(theta, base, lay, payload=loaded).resolved()  # a stiction model's compliance once, not per step
    sim = Simulation(REPLAY, plant=plant, trajectory=NO_REFERENCE, x0=x0, dt=T,
                     duration=L * T, control_period=T, u_max=u_max if commanded else np.inf, dtype="float64")
    tr = rollout(sim, tau)
    return tr.q, tr.x_final


_STATIC = ("lay", "T", "commanded")


@persistent(static_argnames=_STATIC)
def _run(theta, x0s, tau, loaded, base, u_max, lay, T, commanded):
    return jax.vmap(_segment, in_axes=(None, 0, 0, 0) + (None,) * 5)(theta, x0s, tau, loaded, base, u_max, lay, T,
                                                                    commanded)


@persistent(static_argnames=_STATIC)
def _derivatives(theta, x0s, tau, loaded, base, u_max, lay, T, commanded):
    jac = jax.jacfwd(_segment, argnums=(0, 1))
    return jax.vmap(jac, in_axes=(None, 0, 0, 0) + (None,) * 5)(theta, x0s, tau, loaded, base, u_max, lay, T,
                                                               commanded)


CHUNK = 8  # segments per call of the compiled segment programs


def _chunks(S):
    return [(a, min(a + CHUNK, S)) for a in range(0, S, CHUNK)]


class Normal(NamedTuple):
    """The Gauss-Newton normal equations of the residuals at z: H = J^T J, g = J^T r, and ``prior``, the prior's
    share of H (its theta block; H - prior is the data's information)."""

    H: np.ndarray
    g: np.ndarray
    prior: np.ndarray


def _residual_fns(base, lay, seg, u_max, sigma_q, theta_nom, scale, prior):
    """(residual(z), normal(z, r)) of z = (theta, segment start states): the data residuals (S L n, in units of
    sigma_q), the continuity residuals ((S - 1) 2n) and the prior (P); ``normal`` gives the Gauss-Newton normal
    equations (:class:`Normal`) at z with r = residual(z).  They are built segment by segment: each segment's
    positions depend on theta and its own start only, and each continuity residual on theta and two
    neighbouring starts, so the Jacobian costs S (P + 2n) tangents and its rows are never stored together
    (for S segments of L samples, J would be (S L n) x (P + 2 n S); H is (P + 2 n S) square)."""
    n, P = lay.n, lay.size
    u_max = jnp.broadcast_to(jnp.asarray(u_max, jnp.float64), (n,))
    args = dict(base=base, u_max=u_max, lay=lay, T=float(seg.T), commanded=bool(seg.commanded))
    S, L = seg.tau.shape[:2]
    w_cont = np.concatenate([np.full(n, 1.0 / sigma_q), np.full(n, seg.T / sigma_q)])
    link = np.asarray(seg.follows[1:], float)[:, None] * w_cont  # (S - 1, 2n)
    tau = seg.tau
    loaded = seg.payload if seg.payload is not None else np.zeros(S)
    k = 2 * n
    chunks = _chunks(S)

    def per_chunk(fn, theta, x0s):
        """``fn`` over the segments CHUNK at a time (one compiled program whatever S; the last chunk padded by
        repeating its final segment), the outputs joined along the segments."""
        outs = []
        for a, b in chunks:
            pad = CHUNK - (b - a)
            idx = np.concatenate([np.arange(a, b), np.full(pad, b - 1)])
            out = fn(theta, x0s[idx], jnp.asarray(tau[idx]), jnp.asarray(loaded[idx]), **args)
            outs.append(jax.tree.map(lambda v: np.asarray(v)[:b - a], out))
        return jax.tree.map(lambda *v: np.concatenate(v), *outs)

    def prior_res(theta):
        return prior * (linear_of(theta, lay) - theta_nom) / scale

    dprior = np.diag(prior / np.asarray(scale, float)) if lay.coordinates == "linear" else None  # then constant

    def residual(z):
        theta, x0s = jnp.asarray(z[:P]), np.asarray(z[P:]).reshape(S, k)
        q, xf = per_chunk(_run, theta, x0s)
        data = (q - seg.q) / sigma_q
        cont = (xf[:-1] - x0s[1:]) * link
        return np.concatenate([data.ravel(), cont.ravel(), np.asarray(prior_res(theta))])

    def normal(z, r) -> Normal:
        if normal.last is not None and np.array_equal(normal.last[0], z):
            return normal.last[1]
        theta, x0s = jnp.asarray(z[:P]), np.asarray(z[P:]).reshape(S, k)
        (dq_th, dq_x), (dxf_th, dxf_x) = per_chunk(_derivatives, theta, x0s)
        A = np.asarray(dq_th).reshape(S, L * n, P) / sigma_q  # the data rows' theta columns, per segment
        B = np.asarray(dq_x).reshape(S, L * n, k) / sigma_q  # ... and their own start's
        rd = r[:S * L * n].reshape(S, L * n)
        nc = (S - 1) * k
        rc = r[S * L * n:S * L * n + nc].reshape(S - 1, k)
        dp = dprior if dprior is not None else np.asarray(jax.jacfwd(prior_res)(theta))
        H = np.zeros((P + S * k, P + S * k))
        g = np.zeros(P + S * k)
        x = lambda s: slice(P + s * k, P + (s + 1) * k)  # noqa: E731  (segment s's start-state columns)
        H[:P, :P] = np.einsum("slp,slq->pq", A, A) + dp.T @ dp
        AB = np.einsum("slp,slk->spk", A, B)
        BB = np.einsum("slj,slk->sjk", B, B)
        g[:P] = np.einsum("slp,sl->p", A, rd) + dp.T @ r[S * L * n + nc:]
        gB = np.einsum("slk,sl->sk", B, rd)
        for s in range(S):
            H[:P, x(s)] = AB[s]
            H[x(s), x(s)] = BB[s]
            g[x(s)] = gB[s]
        if S > 1:  # continuity: c_s = W (xf_s(theta, x_s) - x_{s+1})
            C = np.asarray(dxf_th)[:-1] * link[:, :, None]  # (S - 1, k, P)
            D = np.asarray(dxf_x)[:-1] * link[:, :, None]  # (S - 1, k, k)
            H[:P, :P] += np.einsum("sip,siq->pq", C, C)
            g[:P] += np.einsum("sip,si->p", C, rc)
            for s in range(S - 1):
                W = link[s]
                H[:P, x(s)] += C[s].T @ D[s]
                H[:P, x(s + 1)] -= C[s].T * W
                H[x(s), x(s)] += D[s].T @ D[s]
                H[x(s + 1), x(s + 1)] += np.diag(W * W)
                H[x(s), x(s + 1)] -= D[s].T * W
                H[x(s + 1), x(s)] = H[x(s), x(s + 1)].T
                g[x(s)] += D[s].T @ rc[s]
                g[x(s + 1)] -= W * rc[s]
        H[P:, :P] = H[:P, P:].T
        normal.last = (np.array(z, copy=True), Normal(H, g, dp.T @ dp))
        return normal.last[1]

    normal.last = None  # (z, Normal): the latest normal equations, which a converged fit's statistics reuse
    return residual, normal


def identify(logs: Sequence[Log], nominal: SerialArm, *, spec: Spec = Spec(), u_max=np.inf,
             delays: Sequence[int] = (0, 1, 2, 3), segment: float = 0.25, sigma_q: Optional[float] = None,
             prior: float = 1.0, iterations: int = 200, rank_rtol: float = 1e-7, initial: str = "inverse_dynamics",
             payload_logs: Sequence[Log] = (), payload_nominal=None, log=None) -> Fit:
    """Fit ``nominal``'s parameters (``spec``) to ``logs``; see the module docstring.

    ``payload_logs``: logs taken with a payload on the last link, the others without it.  Given any, a
    payload's ten inertial parameters are fitted besides (``Spec.payload``): in those logs its pseudo-inertia
    adds to the last link's, and the logs without it tell the two apart (from logs that all carried it, a
    payload cannot be told from the link: give those as ``logs`` and the link's estimate includes it).
    ``payload_nominal``: (mass, com, inertia about its centre) in the tool frame, its nominal value, which
    the prior pulls what the data do not determine toward (default: a point mass of the last link's mass at
    the tool frame's origin).  ``Fit.arm`` is then the arm without it and ``Fit.loaded`` with it.

    ``u_max``: the drive's limit, applied to "commanded" torques; ``sigma_q``: the position noise, the unit of
    the residuals (rad; default 1e-3; the standard errors are rescaled by the residual variance, but it sets
    the prior's weight against the data); ``prior``: weight of the pull toward the
    nominal parameters, per unit of their scale; ``initial``: where the fit starts, ``"inverse_dynamics"``
    (:func:`inverse_dynamics_guess` at each candidate delay, kept where its cost is below the nominal
    model's, else the nominal model) or ``"nominal"``."""
    if initial not in INITIAL:
        raise ValueError(f"initial must be one of {INITIAL} (got {initial!r})")
    if not logs:
        raise ValueError("logs: give at least one log" + (" taken without the payload: from logs that all carried "
                         "it a payload cannot be told from the last link" if payload_logs else ""))
    carried = [False] * len(logs) + [True] * len(payload_logs)
    logs = list(logs) + list(payload_logs)
    spec = spec._replace(payload=bool(payload_logs))
    n = nominal.n_joints
    nominal, projections = physical(nominal)  # a published table may hold links no body has: start from the nearest
    if log:
        for p in projections:
            log(f"nominal model: {p.describe()}")
    for lg in logs:
        if lg.q.shape[1] != n:
            raise ValueError(f"{lg.path}: {lg.q.shape[1]} joints, the arm {n}")
    nominal_payload = None
    if payload_logs:
        m, c, I = (max(float(nominal.mass[-1]), 1e-3), None, None) if payload_nominal is None else (
            tuple(payload_nominal) + (None, None))[:3]
        c = (0.0, 0.0, 0.0) if c is None else c
        if not 0 < float(m) < math.inf:
            raise ValueError(f"payload_nominal: the mass must be in (0, inf) kg (got {m!r})")
        nominal_payload = payload_in_joint_frame(nominal, m, c, I)
    lay = layout(nominal, spec)
    pi_nom = initial_theta(nominal, lay._replace(coordinates="linear"), nominal_payload)
    scale = scales(nominal, lay, pi_nom)
    period = logs[0].T
    L = max(2, int(round(segment / period)))
    sigma = float(sigma_q) if sigma_q else 1e-3
    times = {}
    clock = time.perf_counter()
    lin = lay._replace(coordinates="linear")
    delays = [int(d) for d in delays]

    @functools.lru_cache(None)
    def guess_at(d):  # on the whole logs, also for the delay search's short fits: more data, a better start (on the
        # PUMA's 2 s logs their first 6 iterations reached 1.26e4 from it at the true delay, 2.39e5 from the prefix's)
        return (inverse_dynamics_guess(logs, nominal, lin, d, pi_nom, scale, u_max, carried=carried,
                                       trim=max(delays))
                if initial == "inverse_dynamics" else None)

    fits, screen = {}, {}
    short = prefix(logs, L, max(delays), DELAY_SEGMENTS)
    if len(delays) > 1 and short is not None:
        # the delay from short fits on the logs' first DELAY_SEGMENTS segments, then one full fit at it
        segs = {d: cut(short, L, d, carried, T=period) for d in delays}
        budget = min(iterations, DELAY_MAX_ITERATIONS)
        screen, found, open_ = _screen(nominal, lin, segs, u_max, sigma, pi_nom, scale, prior,
                                       {d: guess_at(d) for d in delays}, budget, log, DELAY_SEGMENTS)
        states = None
        close = [d for d in open_ if screen[d] <= DELAY_CLOSE * min(screen.values())]
        search = {"prefix_segments": DELAY_SEGMENTS, "prefix": dict(screen), "whole_logs": {}}
        if len(close) > 1:  # the prefix does not tell them apart (a short log absorbs a sample's delay): all of it
            if log:
                log(f"delays {', '.join(map(str, close))}: the first segments do not tell them apart: fitted on the "
                    "whole logs")
            more, found, _ = _screen(nominal, lin, {d: cut(logs, L, d, carried, T=period) for d in close}, u_max, sigma,
                                  pi_nom, scale, prior, {d: found[d][:lin.size] for d in close}, budget, log, None)
            screen.update(more)
            search["whole_logs"] = more
            chosen = min(more, key=more.get)
            states = found[chosen][lin.size:]  # the whole logs' segments: the full fit's own
        else:
            chosen = min(screen, key=screen.get)
        start_pi = found[chosen][:lin.size]
        times["delay_search_s"] = time.perf_counter() - clock
        clock = time.perf_counter()
        delays_full = [chosen]
    else:
        start_pi, states, delays_full, search = None, None, delays, None
    for d in delays_full:
        seg = cut(logs, L, d, carried, T=period)
        fits[d] = _fit(nominal, lay, seg, u_max, sigma, pi_nom, scale, prior, iterations, log,
                       {"delay_search": start_pi, "inverse_dynamics": guess_at(d)},
                       states)
        if log:
            log(f"delay {d} samples: residual cost {fits[d][1]:.6e} after {fits[d][2]} iterations")
    times["fit_s"] = time.perf_counter() - clock
    clock = time.perf_counter()
    best = min(fits, key=lambda d: fits[d][1])
    rss = screen or {d: float(f[1]) for d, f in fits.items()}
    z, cost, it, seg, res, normal, start = fits[best]
    lay = lay._replace(coordinates="linear")
    P = lay.size
    r = np.asarray(res(z))
    H, _, H_prior = normal.last[1] if normal.last is not None else normal(z, r)  # a converged fit's latest
    nd = seg.q.size
    data = r[:nd].reshape(seg.q.shape) * sigma  # rad
    dof = max(nd - P - seg.x0.size, 1)
    s2 = float(np.sum(data ** 2) / dof)
    estimate = z[:P]
    # What the data determine: the information of the linear parameters with the segment states eliminated (their
    # Schur complement), without the prior, in units of each parameter's scale; its eigenvalues below rank_rtol
    # of the largest are directions the data do not see.  The covariance is the data's on the directions they
    # see, plus the prior's on the others (variance 1 / prior^2 in those units): inverting the whole information
    # instead would mix eigenvalues 1e15 apart, below double precision's reach.  A parameter is identifiable where
    # its component along the unseen directions is below 0.1; its standard error then holds both shares (the
    # prior's is what the estimate may be off by where the nominal model is: on the PUMA it is the larger one for
    # most parameters).
    variance = s2 / sigma ** 2
    if P:
        A, B, C = H[:P, :P] - H_prior, H[:P, P:], H[P:, P:]
        F = A - B @ solve_spd(C, B.T)
        Fpi = (F + F.T) / 2 * np.outer(scale, scale)
        w, V = np.linalg.eigh(Fpi)
        seen = w >= rank_rtol * max(w.max(), 1e-300)
        null = V[:, ~seen]
        cov_seen = (V[:, seen] / w[seen]) @ V[:, seen].T * variance  # scaled units
        data_sd = np.sqrt(np.maximum(np.diag(cov_seen), 0.0))
        prior_sd = np.linalg.norm(null, axis=1) * np.sqrt(variance) / max(prior, 1e-300)
        unseen = np.linalg.norm(null, axis=1)
    else:
        w, V, seen, null = np.zeros(0), np.zeros((0, 0)), np.zeros(0, bool), np.zeros((0, 0))
        data_sd = prior_sd = unseen = np.zeros(0)
    identifiable = unseen < 0.1
    arm = arm_of(jnp.asarray(z[:P]), nominal, lay, nonnegative=True)
    # a parameter the data do not determine has no standard error: its spread is the prior's, not the data's
    stderr = np.where(identifiable, np.hypot(data_sd, prior_sd) * scale, np.nan)
    stderr_data = np.where(identifiable, data_sd * scale, np.nan)
    combos = combinations(V[:, seen], w[seen], scale, lay.names, estimate, variance, identifiable)
    payload, loaded = None, None
    if lay.spec.payload:
        k = 10 * (lay.bodies - 1)
        m, c, I = payload_in_tool_frame(nominal, estimate[k:k + 10])
        payload = {"mass": m, "com": c.tolist(), "inertia": I.tolist(),
                   "mass_stderr": float(stderr[k]) if identifiable[k] else None,
                   "mass_identifiable": bool(identifiable[k])}
        loaded = arm_of(jnp.asarray(z[:P]), nominal, lay, nonnegative=True, payload=1.0)
    rms = np.sqrt(np.mean(data ** 2, axis=(0, 1)))
    failed = failure(rms, sigma_q, logs, delays)
    times["covariance_s"] = time.perf_counter() - clock
    return Fit(arm, lay.names, estimate, stderr,
               pi_nom, identifiable, int(P - null.shape[1]), best,
               rms, rss, it,
               float(np.sqrt(s2)), seg.q, seg.q + data, seg.T, np.sort(w)[::-1], start, payload, loaded,
               tuple(projections), unseen, tuple(combos),
               failed, times, stderr_data, search)


DELAY_SEGMENTS = 8  # the delay is chosen by fits on this many segments at the logs' start (where there are more)
DELAY_ITERATIONS = 6  # Levenberg-Marquardt iterations per round of those fits (linear coordinates)
DELAY_MAX_ITERATIONS = 36  # ... and in all, at most
DELAY_KEEP = 10.0  # a candidate above the best's cost this many times after a round stops (a wrong lead seen: 2.7)
DELAY_CHI2 = 100.0  # a converged candidate above the converged best by more in chi-square (the best's cost per degree
# of freedom its unit) is ruled out: a likelihood ratio beyond e^50 (e^5 were the residuals correlated over 10 samples;
# on the PUMA's 2 s logs one sample off was 1.9e3 above the true delay, whose cost was at the noise)
DELAY_CLOSE = 2.0  # candidates not ruled out and within this factor of the best's cost on the first segments are
# fitted again on all of it


def _screen(nominal, lin, segs, u_max, sigma, pi_nom, scale, prior, guesses, iterations, log, segments):
    """The delay search: fits in linear coordinates at every candidate delay (``segs``; ``segments``: how many, for
    the log, None: the whole logs), in rounds of DELAY_ITERATIONS until converged or out (DELAY_KEEP), at most
    ``iterations``, while the ranking is open (a cost before convergence ranks how far LM has got, not the delay).
    A converged candidate is ruled out once the converged best's cost is below its own by DELAY_CHI2 in chi-square.
    Returns the costs, the estimates (linear parameters, then the segments' start states) by delay, and the delays not
    ruled out."""
    runs = {}

    def out(r):  # ruled out: far above the best after a round, or converged and told apart from the converged best
        if not r["it"]:
            return False
        lead = min((q for q in runs.values() if q["it"]), key=lambda q: q["cost"])  # the best that has run a round
        return r["cost"] > DELAY_KEEP * lead["cost"] or (r["converged"] and lead["converged"]
                                                         and r["cost"] - lead["cost"] > DELAY_CHI2 * lead["cost"] / r["dof"])

    for d, seg in segs.items():
        res, normal = _residual_fns(nominal, lin, seg, u_max, sigma, pi_nom, scale, prior)
        z, origin = _start(res, pi_nom, seg.x0.ravel(), {"guess": guesses[d]})
        runs[d] = {"res": res, "normal": normal, "z": z, "cost": origin["cost_" + origin["method"]], "it": 0,
                   "converged": False, "dof": max(seg.q.size - lin.size - seg.x0.size, 1)}

    def running(r):  # every candidate runs a first round; after it, the rule
        return r["it"] == 0 or (not r["converged"] and r["it"] < iterations and not out(r))

    def contested():  # two candidates not ruled out: the ranking is open
        return sum(not out(r) for r in runs.values()) > 1

    where = f"on the first {segments} segments" if segments else "on the whole logs"
    while contested() and any(running(r) for r in runs.values()):
        for d in sorted(runs, key=lambda d: runs[d]["cost"]):  # the best first: where it converges, the others may stop
            r = runs[d]
            if not running(r):
                continue
            r["z"], r["cost"], it, r["converged"] = levenberg_marquardt(
                r["res"], r["normal"], r["z"], min(DELAY_ITERATIONS, iterations - r["it"]), tol=CHI2_TOL)
            r["it"] += it
            if log:
                log(f"delay {d} samples, {where}: residual cost {r['cost']:.6e} after {r['it']} iterations"
                    + (" (converged)" if r["converged"] else ""))
    return ({d: float(r["cost"]) for d, r in runs.items()}, {d: r["z"] for d, r in runs.items()},
            [d for d, r in runs.items() if not out(r)])


def _start(res, pi_nom, x0, guesses: dict):
    """Where a fit starts: of the nominal model and the ``guesses`` (name: linear parameters, or None), the one of
    lowest cost; the segments' start states ``x0``.  Returns z and the record of every cost."""
    z = np.concatenate([pi_nom, x0])
    origin = {"method": "nominal", "cost_nominal": cost_of(res, z)}
    best = origin["cost_nominal"]
    for name, guess in guesses.items():
        if guess is not None:
            z_guess = np.concatenate([guess, x0])
            origin["cost_" + name] = c = cost_of(res, z_guess)
            if c < best:
                z, best, origin["method"] = z_guess, c, name
    return z, origin


INITIAL = ("inverse_dynamics", "nominal")  # where the fit starts


CHI2_TOL = 1e-2  # a step lowering the cost (a chi-square: residuals in units of the noise) by less is small
_linear_of = jax.jit(linear_of, static_argnums=1)
_dlinear_of = jax.jit(jax.jacfwd(linear_of), static_argnums=1)


def _fit(nominal, lay, seg, u_max, sigma, pi_nom, scale, prior, iterations, log, guesses: dict, states=None):
    """The fit at one delay, in three stages.  (1) LM in linear coordinates from the initial guess: a few
    steps, since the directions the data do not see are flat there.  If that estimate is a physical arm,
    it is the answer.  Else (2) the physical arm nearest it in the metric of the cost's quadratic model
    about it, segment states eliminated (a convex problem solved on the host without simulating,
    :func:`~jaxarm.identify.model.nearest_consistent`), and (3) LM in log-Cholesky coordinates from there,
    the segment states moved with it, which then starts at the bottom of the curved valley instead of
    crawling down it.  Returns the estimate in linear coordinates, the cost, the iterations, the
    segments, the residual and Jacobian functions of linear coordinates, and where stage 1 started.
    Stage 1 starts from the lowest-cost of the nominal model and the ``guesses`` (:func:`_start`), with the
    segments' measured start states or ``states``.  Where the last stage converged, ``normal.last`` holds its latest
    normal equations, in linear coordinates, for the statistics."""
    P = lay.size
    lin = lay._replace(coordinates="linear")
    res, normal = _residual_fns(nominal, lin, seg, u_max, sigma, pi_nom, scale, prior)
    z, origin = _start(res, pi_nom, seg.x0.ravel() if states is None else states, guesses)
    if log:
        log(f"  start: {origin['method'].replace('_', ' ')} ("
            + ", ".join(f"{k[5:].replace('_', ' ')} model cost {v:.6e}" for k, v in origin.items() if k != "method") + ")")
    z, cost, it, converged = levenberg_marquardt(res, normal, z, iterations, log, tol=CHI2_TOL)
    if not converged:
        normal.last = None
    fcs = [i for i, name in enumerate(lay.names) if name.endswith(".fc")]
    if nominal.fc_model == "stiction" and np.any(z[fcs] < 0):  # the law holds |fc|: the same cost; the normal
        z[fcs], normal.last = np.abs(z[fcs]), None  # equations built at a negative fc have its columns' signs flipped
    if not lay.bodies or (np.isfinite(cost) and consistent(z[:P], lin)):
        return z, cost, it, seg, res, normal, origin
    if log:
        log("  the linear-coordinate estimate is not physically consistent: its nearest consistent model")
    H = (normal.last[1] if normal.last is not None else normal(z, res(z))).H  # the converged iterate's
    K = solve_spd(H[P:, P:], H[P:, :P])  # the segment states' best shift per unit shift of pi: -K
    F = H[:P, :P] - H[:P, P:] @ K
    target = z[:P]
    k = 10 * lay.bodies
    start = np.concatenate([pi_nom[:k], np.maximum(target[k:], 1e-3 * scale[k:])])
    pi = nearest_consistent(target, (F + F.T) / 2, lay, start)
    theta = theta_of_linear(pi, lay)
    x = z[P:] - K @ (pi - target)
    res_pi, normal_pi = res, normal  # the simulation runs on pi; the chain rule maps its normal equations to theta

    def lin_z(z):
        return np.concatenate([np.asarray(_linear_of(jnp.asarray(z[:P]), lay)), z[P:]])

    def res(z):
        return res_pi(lin_z(z))

    def normal(z, r):
        H, g, prior_H = normal_pi(lin_z(z), r)
        D = np.asarray(_dlinear_of(jnp.asarray(z[:P]), lay))  # d pi / d theta
        H = H.copy()
        H[:P, :] = D.T @ H[:P, :]
        H[:, :P] = H[:, :P] @ D
        g = g.copy()
        g[:P] = D.T @ g[:P]
        return Normal(H, g, D.T @ prior_H @ D)

    normal_pi.last = None
    z, cost, it2, converged = levenberg_marquardt(res, normal, np.concatenate([theta, x]), iterations, log, tol=CHI2_TOL)
    if not converged:
        normal_pi.last = None
    return lin_z(z), cost, it + it2, seg, res_pi, normal_pi, origin
