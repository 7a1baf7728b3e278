"""The rollout: one ``lax.scan`` over control samples, RK4 plant steps inside, and its summary sums.

The simulation description is :mod:`jaxarm.simulation`, the actuator model
:mod:`jaxarm.actuator`, the summary types and accumulators :mod:`jaxarm.summary`,
and the batched, sharded evaluation :mod:`jaxarm.batch`.

The control input is computed once per control period T and held over it
(zero-order hold), as the book's TRESP holds it over each RK period.  With
``control_period == dt`` that is continuous control in the book's sense; with
T a multiple of dt it is digital control (Section 3.5).  Holding the input
(rather than re-evaluating the law at the RK stages) keeps the law's state a
discrete-time state, updated once per sample, and evaluates the law once per
step: the cheaper and, for digital control, the physically right choice.

Everything numeric -- gains, plant parameters, trajectory, limits, initial
state -- is a traced argument, so ``jax.vmap`` over any of them is one line
and ``jax.grad``/``jax.jvp`` go through.  Two outputs share one scan:
:func:`rollout` returns the full :class:`Trace`, :func:`evaluate` only the
running :class:`Summary` (cost sums), so large batches never store traces.

A rollout that leaves the state bound (|q|, |q'| > ``state_bound``, or a
non-finite value) is frozen at its last good state and flagged ``diverged``;
its error keeps accumulating, so costs are large but finite, and so are their
gradients.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from jaxarm import actuator as act
from jaxarm import sensors
from jaxarm._pytree import components, tied_to
from jaxarm.actuator import saturate
from jaxarm.controllers import Observation
from jaxarm.integrate import rk4_step
from jaxarm.simulation import Simulation, _cast, validated
from jaxarm.summary import StepInfo, Summary, Sums, Trace, compensated_add


# Up to this many joints the RK4 stages are written out; beyond, they run as a loop of one
# compiled copy of the dynamics (a 6-joint arm's rollout compiles ~2.7x faster, see rk4_step).
UNROLLED_JOINTS = 3


def run(sim: Simulation, gains, record: bool):
    """The scan of ``sim`` with the law's parameters ``gains``: a Trace (``record``) or the Summary."""
    dtype = jnp.dtype(sim.dtype)
    n = sim.plant.n_joints
    plant, traj = _cast(sim.plant, dtype), _cast(sim.trajectory, dtype)
    gains = _cast(gains, dtype)
    sensor = sensors.cast(sim.sensor, dtype)
    actuator = _cast(sim.actuator, dtype)
    key = jax.random.PRNGKey(0) if sim.key is None else sim.key
    u_max = jnp.broadcast_to(jnp.asarray(sim.u_max, dtype), (n,))
    tau_d = jnp.broadcast_to(jnp.asarray(sim.tau_d, dtype), (n,))
    jump = 0.5 * u_max if sim.chatter_jump is None else jnp.broadcast_to(jnp.asarray(sim.chatter_jump, dtype), (n,))
    w0, w1 = (jnp.asarray(w, dtype) for w in sim.cost_window)
    dt, T = jnp.asarray(sim.dt, dtype), jnp.asarray(sim.period, dtype)
    bound = jnp.asarray(sim.state_bound, dtype)
    ctrl = sim.controller
    accs = sim.accumulators

    if sim.x0 is None:
        ref0 = traj(jnp.zeros((), dtype))
        q0, qd0 = ref0.q * jnp.ones(n, dtype), ref0.qdot * jnp.ones(n, dtype)
    else:
        x0 = jnp.asarray(sim.x0, dtype)
        q0, qd0 = x0[:n], x0[n:]

    def disturbance(t):
        return tau_d if sim.disturbance_fn is None else tau_d + sim.disturbance_fn(t)

    def plant_step(x, t, u):
        def f(t, x):
            q, qd = x
            return qd, plant.forward_dynamics(q, qd, u, disturbance(t))

        return rk4_step(f, t, x, dt, unroll=n <= UNROLLED_JOINTS)

    zeros = jnp.zeros(n, dtype)
    summary0 = Summary(
        ise=zeros, itae=zeros, max_abs_error=zeros, peak_error=zeros, effort=zeros, excess=zeros,
        peak_command=zeros, peak_applied=zeros, final_error=zeros,
        window_time=jnp.zeros((), dtype), diverged=jnp.zeros((), bool),
        diverged_at=jnp.asarray(jnp.inf, dtype), torque_variation=zeros, saturated_fraction=zeros,
        chatter=zeros, extra={name: a.init(n, dtype) for name, a in accs},
    )

    def advance(x, astate, u_prev, sc, t, ref, u_cmd, u_sat):
        """One RK4 step from t with the held command through the actuator, and the running sums at t."""
        s, comp = sc
        u_app, astate = act.step(actuator, astate, u_sat, dt) if actuator.dynamic else (u_sat, astate)
        e = ref.q - x[0]
        w = ((t >= w0) & (t < w1)).astype(dtype)
        x_new = plant_step(x, t, u_app)
        ok = ~s.diverged & jnp.all((jnp.abs(x_new[0]) <= bound) & (jnp.abs(x_new[1]) <= bound))  # NaN fails too
        x_new = jax.tree.map(lambda a, b: jnp.where(ok, a, b), x_new, x)
        over = jnp.maximum(jnp.abs(u_cmd) - u_max, 0.0)
        du = jnp.where(t > 0, jnp.abs(u_app - u_prev), 0.0)  # no jump before the first step
        terms = Sums(ise=w * dt * e**2, itae=w * dt * t * jnp.abs(e), effort=dt * u_app**2, excess=dt * over**2,
                     variation=du, saturated=dt * (jnp.abs(u_cmd) >= u_max).astype(dtype))
        sums, comp = compensated_add(Sums(s.ise, s.itae, s.effort, s.excess, s.torque_variation,
                                          s.saturated_fraction), comp, terms)
        info = StepInfo(t, dt, x[0], x[1], ref.q, ref.qdot, e, u_cmd, u_app, u_max, w) if accs else None
        s = Summary(
            ise=sums.ise,
            itae=sums.itae,
            max_abs_error=jnp.maximum(s.max_abs_error, w * jnp.abs(e)),
            peak_error=jnp.maximum(s.peak_error, jnp.abs(e)),
            effort=sums.effort,
            excess=sums.excess,
            peak_command=jnp.maximum(s.peak_command, jnp.abs(u_cmd)),
            peak_applied=jnp.maximum(s.peak_applied, jnp.abs(u_app)),
            final_error=s.final_error,
            window_time=s.window_time,  # counted after the loop
            diverged=s.diverged | ~ok,
            diverged_at=jnp.where(s.diverged | ok, s.diverged_at, t + dt),
            torque_variation=sums.variation,  # per second after the loop
            saturated_fraction=sums.saturated,  # as a fraction after the loop
            chatter=s.chatter + (du > jump).astype(dtype),  # per sample after the loop
            extra={name: a.update(s.extra[name], info) for name, a in accs},
        )
        out = (t, x[0], x[1], ref.q, ref.qdot, e, u_app) if record else None
        return x_new, astate, u_app, (s, comp), out

    def sample(carry, xs):
        k, noise = xs
        x, cstate, sstate, astate, u_prev, sc = carry  # sc: (Summary, compensation terms)
        t = k * T
        ref = traj(t)
        if sensor.ideal:
            q_m, qd_m = x
        else:
            q_m, qd_m, sstate = sensors.measure(sensor, sstate, x[0], x[1], noise, T)
        obs = Observation(t, q_m, qd_m, u_max)
        u_cmd, cstate_new = ctrl.step(gains, cstate, plant, obs, ref, T)
        u_sat = saturate(u_cmd, u_max, sim.saturation)
        if sim.substeps == 1:  # continuous control: one RK step per sample
            x, astate, u_prev, sc, out = advance(x, astate, u_prev, sc, t, ref, u_cmd, u_sat)
            out = None if out is None else jax.tree.map(lambda a: a[None], out)
        else:
            def sub(c, j):
                tj = (k * sim.substeps + j) * dt
                x, astate, u_prev, sc, out = advance(*c, tj, traj(tj), u_cmd, u_sat)
                return (x, astate, u_prev, sc), out

            (x, astate, u_prev, sc), out = _scan(sub, (x, astate, u_prev, sc), jnp.arange(sim.substeps))
        rec = (out, u_cmd, q_m, qd_m, cstate) if record else None
        return (x, cstate_new, sstate, astate, u_prev, sc), rec

    comp0 = Sums(*(jnp.zeros_like(a) for a in (zeros,) * len(Sums._fields)))
    sstate0 = () if sensor.ideal else sensors.init(sensor, q0, qd0)
    astate0 = act.init(n, dtype) if actuator.dynamic else ()
    carry0 = ((q0, qd0), ctrl.init(n, dtype), sstate0, astate0, zeros, (summary0, comp0))
    carry0 = tied_to(carry0, sim, gains)  # batched and with a tangent from the start: one trace of the body per layer
    # the noise depends on the key and the sample only: drawn once, before the scan
    noise = sensors.noise_sequence(key, sim.samples, n, dtype) if sensor.noisy else jnp.zeros((sim.samples, 0), dtype)
    (x, _, _, _, _, (s, _)), rec = _scan(sample, carry0, (jnp.arange(sim.samples), noise), checkpoint=True)
    t_end = jnp.asarray(sim.duration, dtype)
    ts = jnp.arange(sim.steps) * dt  # the step start times, computed as in the loop
    window_steps = jnp.sum((ts >= w0) & (ts < w1))
    s = s._replace(
        final_error=traj(t_end).q - x[0],
        window_time=window_steps.astype(dtype) * dt,
        torque_variation=s.torque_variation / t_end,
        saturated_fraction=s.saturated_fraction / t_end,
        chatter=s.chatter / sim.samples,
        extra={name: (a.finish(s.extra[name], sim) if a.finish else s.extra[name]) for name, a in accs},
    )
    if not record:
        return s
    (t, q, qd, qdes, qddes, e, u_app), u_cmd, q_m, qd_m, cstates = rec
    flat = lambda a: a.reshape((-1,) + a.shape[2:])
    held = lambda a: jnp.repeat(a, sim.substeps, axis=0)
    return Trace(
        t=flat(t), q=flat(q), qdot=flat(qd), q_d=flat(qdes), qdot_d=flat(qddes), e=flat(e),
        u_cmd=held(u_cmd), u_applied=flat(u_app), q_measured=held(q_m), qdot_measured=held(qd_m),
        ctrl_state=jax.tree.map(held, cstates), x_final=jnp.concatenate(x), summary=s,
    )


def _scan(body, carry0, xs, checkpoint=False):
    """``lax.scan`` with the rollout's memory layout and checkpointing.

    Layout: under ``vmap`` a carried (n,) vector becomes a (batch, n) array
    with the joint index fastest in memory, which the arm's per-joint
    arithmetic reads with stride n; split along its first axis, every carried
    array is a contiguous (batch,) array (measured: 10-20 % faster rollouts).
    The body still sees the original pytree.

    ``checkpoint=True`` (for reverse mode; it changes nothing in a forward
    evaluation): each step is checkpointed, and the steps are grouped into
    segments of about sqrt(N) that are checkpointed again, so the backward
    pass stores one carry per segment plus the carries of the one segment it
    is working on -- about 2 sqrt(N) carries instead of N -- for one extra
    forward pass.
    """
    leaves, treedef = jax.tree.flatten(carry0)
    split = [jnp.ndim(a) > 0 for a in leaves]

    def pack(carry):
        return [tuple(components(a)) if sp else a for a, sp in zip(jax.tree.leaves(carry), split)]

    def unpack(parts):
        return treedef.unflatten([jnp.stack(p) if sp else p for p, sp in zip(parts, split)])

    def packed(parts, x):
        carry, out = body(unpack(parts), x)
        return pack(carry), out

    steps = jax.tree.leaves(xs)[0].shape[0]
    seg = _segment_length(steps) if checkpoint else 1
    if seg == 1:
        parts, out = jax.lax.scan(jax.checkpoint(packed) if checkpoint else packed, pack(carry0), xs)
        return unpack(parts), out
    step = jax.checkpoint(packed)
    head = steps - steps % seg
    segments = jax.tree.map(lambda a: a[:head].reshape((head // seg, seg) + a.shape[1:]), xs)
    parts, out = jax.lax.scan(jax.checkpoint(lambda c, x: jax.lax.scan(step, c, x)), pack(carry0), segments)
    out = jax.tree.map(lambda a: a.reshape((head,) + a.shape[2:]), out)
    if head < steps:
        parts, tail = jax.lax.scan(step, parts, jax.tree.map(lambda a: a[head:], xs))
        out = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), out, tail)
    return unpack(parts), out


def _segment_length(steps: int) -> int:
    """Steps per checkpointed segment: about sqrt(steps); 1 (no segments) for short scans.

    A divisor of ``steps`` within a factor 2 of sqrt(steps) where there is one (1,000 steps: 25 or 40),
    so that no tail of leftover steps needs a scan of its own: the tail's scan is a second copy of the
    loop's body in the program, which every transformation and XLA's compiler then go through twice.
    Without such a divisor (a prime number of steps), sqrt(steps) and the tail."""
    if steps < 64:
        return 1
    root = math.isqrt(steps)
    near = [d for d in range(2, 2 * root + 1) if steps % d == 0 and 4 * d * d >= steps]  # sqrt(N)/2 <= d <= 2 sqrt(N)
    return min(near, key=lambda d: (abs(math.log(d / math.sqrt(steps))), d)) if near else root


_run_jit = jax.jit(run, static_argnames=("record",))


def rollout(sim: Simulation, gains) -> Trace:
    """Simulate ``sim`` with ``gains`` (the law's parameter pytree, e.g. :class:`Gains`); the full trace."""
    return _run_jit(sim, validated(sim, gains), True)


def evaluate(sim: Simulation, gains) -> Summary:
    """Simulate ``sim`` with ``gains`` (the law's parameter pytree); only the running sums."""
    return _run_jit(sim, validated(sim, gains), False)


