"""What a rollout returns: the running :class:`Summary`, the full :class:`Trace`, extra accumulators.

The Summary is accumulated inside the scan, so a batched evaluation returns
per-rollout statistics without storing any trace.  Besides the error
integrals it holds the deployability metrics of the applied input (total
variation per second, time at the limit, chatter).  A statistic of one's own
is an :class:`Accumulator` passed to ``Simulation(accumulators=...)``: it is
updated at every RK step from a :class:`StepInfo` and comes back in
``summary.extra[name]``; the loop itself is not edited.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional

import jax


class Summary(NamedTuple):
    """Running statistics over the rollout, per joint (Riemann sums at the step starts)."""

    ise: Any  # integral of e^2 over the cost window
    itae: Any  # integral of t |e| over the cost window
    max_abs_error: Any  # max |e| over the cost window
    peak_error: Any  # max |e| over the whole horizon
    effort: Any  # integral of u_applied^2
    excess: Any  # integral of (|u_cmd| - u_max)_+^2, commanded beyond the limit
    peak_command: Any  # max |u_cmd|
    peak_applied: Any  # max |u_applied|
    final_error: Any  # e at the end of the horizon
    window_time: Any  # length of the cost window inside the horizon
    diverged: Any  # left the state bound
    diverged_at: Any  # time it did (inf if never)
    torque_variation: Any = None  # sum of |u_applied(step) - u_applied(step - 1)| per second of horizon
    saturated_fraction: Any = None  # share of the horizon with |u_cmd| >= u_max
    chatter: Any = None  # jumps of u_applied larger than chatter_jump, per control sample
    extra: Any = None  # {name: value} of the Simulation's extra accumulators


class Trace(NamedTuple):
    """Time series at the start of every RK step (length ``sim.steps``)."""

    t: Any
    q: Any
    qdot: Any
    q_d: Any
    qdot_d: Any
    e: Any  # q_d - q (true error)
    u_cmd: Any  # commanded input, held over the control period
    u_applied: Any  # after saturation and actuator dynamics: what reaches the plant over each step
    q_measured: Any  # what the law saw (sensor output), held over the control period
    qdot_measured: Any
    ctrl_state: Any  # controller state used for that step
    x_final: Any  # (q, q') at the end of the horizon
    summary: Summary


class StepInfo(NamedTuple):
    """What an accumulator sees at each RK step (values at the step start)."""

    t: Any
    dt: Any
    q: Any
    qdot: Any
    q_d: Any
    qdot_d: Any
    e: Any
    u_cmd: Any
    u_applied: Any
    u_max: Any
    in_window: Any  # 1.0 inside the cost window, else 0.0


class Accumulator(NamedTuple):
    """A running statistic: ``init(n_joints, dtype) -> value``, ``update(value, StepInfo) -> value``,
    and optionally ``finish(value, sim) -> value`` after the last step."""

    init: Callable
    update: Callable
    finish: Optional[Callable] = None


class Sums(NamedTuple):
    """The integrals of the Summary, or their compensation terms."""

    ise: Any
    itae: Any
    effort: Any
    excess: Any
    variation: Any
    saturated: Any


def compensated_add(total, comp, term):
    """One step of Kahan's compensated summation, leaf by leaf.

    The integrals add thousands of small terms; a plain float32 running sum
    of 10,000 squared errors is off by about 4e-5 relative, the compensated
    one by about 1e-7 (the error of the simulated trajectory itself).
    """
    y = jax.tree.map(lambda t, c: t - c, term, comp)
    new = jax.tree.map(lambda a, b: a + b, total, y)
    return new, jax.tree.map(lambda n_, a, b: (n_ - a) - b, new, total, y)
