"""What a law measures: encoder quantisation, noise, measurement delay, rate estimation.

A :class:`Sensor` sits between the plant and whatever law the simulation
runs: at every control sample the rollout passes the true (q, q') through
:func:`measure`, and the law's :class:`~jaxarm.controllers.Observation` holds
the result.  So it composes with every law of Table 3.4-1, with the
anti-windup wrappers and with the digital laws, without wrapping any of them.

The chain, per joint, at sample k:

1. encoder: q_enc = quantum * round(q / quantum)   (``quantum=None``: exact)
2. noise:   q_m = q_enc + noise_std n_k,  q'_m = q' + rate_noise_std n'_k, with
   n, n' standard normal drawn from ``jax.random.fold_in(key, k)`` -- one key
   makes the whole sequence, so a rollout is reproducible for a key and
   ``vmap`` over keys gives independent realisations (the rollout draws the
   sequence before its scan, once per key, see :func:`noise_sequence`);
3. delay:   the law sees (q_m, q'_m) of sample k - delay;
4. rate:    ``velocity="measured"`` passes q'_m on (a tachometer or the
   drive's own estimate); ``"difference"`` replaces it by a backward
   difference of the delayed positions through a first-order filter,
   v_k = p v_{k-1} + (1 - p)(q_k - q_{k-1})/T (the estimator of
   :func:`jaxarm.digital.position_only`).

Gradients: rounding has a zero derivative almost everywhere, which would cut
the feedback path out of every gradient; the encoder therefore uses the
straight-through rule (the value is quantised, the derivative is that of the
identity).  Noise is additive, so its gradient is exact for a fixed key.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from jaxarm._pytree import check_number, check_positive, check_shape, pytree_dataclass

VELOCITY_SOURCES = ("measured", "difference")


@pytree_dataclass(static=("max_delay", "velocity", "line"))
class Sensor:
    """Joint sensing of the control loop; the default is ideal (exact q and q', no delay).

    quantum         encoder resolution (rad), scalar or per joint, >= 0; ``None`` = exact (0 is exact
                    too, as a number, so exact and quantised sensors stack and vmap together)
    noise_std       std of additive noise on q (rad), >= 0; ``None`` = none
    rate_noise_std  std of additive noise on a measured q' (rad/s), >= 0; ``None`` = none
    delay           measurement delay in whole control samples, 0 <= delay <= max_delay
    max_delay       length of the delay line (static); default: ``delay``.  Give it
                    when ``delay`` is to be traced or vmapped
    velocity        ``"measured"`` or ``"difference"`` (rate estimated from positions)
    rate_pole       pole p of the rate estimator's filter, in [0, 1)

    ``line`` (not an argument) is the delay line's length: ``max_delay``, or ``delay``.
    """

    quantum: Any = None
    noise_std: Any = None
    rate_noise_std: Any = None
    delay: Any = 0
    max_delay: Optional[int] = None
    velocity: str = "measured"
    rate_pole: Any = 0.0
    line: int = dataclasses.field(default=0, init=False)

    def __post_init__(self):
        if self.quantum is not None:
            check_positive("sensor.quantum", self.quantum, allow_zero=True)
        for name in ("noise_std", "rate_noise_std"):
            if getattr(self, name) is not None:
                check_positive(f"sensor.{name}", getattr(self, name), allow_zero=True)
        if self.velocity not in VELOCITY_SOURCES:
            raise ValueError(f"sensor.velocity must be one of {VELOCITY_SOURCES} (got {self.velocity!r})")
        if self.velocity == "difference" and self.rate_noise_std is not None:
            raise ValueError("sensor.rate_noise_std applies to a measured rate; velocity='difference' has none")
        concrete = not isinstance(self.delay, jax.core.Tracer)
        check_number("sensor.delay", self.delay)
        if concrete:
            d = np.asarray(self.delay)
            if d.shape != () or d.dtype.kind not in "iuf" or d != np.round(d) or d < 0:
                raise ValueError(f"sensor.delay must be a whole number of samples >= 0 (got {self.delay!r})")
        if self.max_delay is None:
            if not concrete:
                raise ValueError("sensor.max_delay must be given when sensor.delay is traced")
            line = int(np.asarray(self.delay))
        else:
            if isinstance(self.max_delay, bool) or not isinstance(self.max_delay, (int, np.integer)) or self.max_delay < 0:
                raise ValueError(f"sensor.max_delay must be an integer >= 0 (got {self.max_delay!r})")
            line = int(self.max_delay)
            if concrete and int(np.asarray(self.delay)) > line:
                raise ValueError(f"sensor.delay must be in [0, max_delay={line}] (got {self.delay!r})")
        object.__setattr__(self, "line", line)
        if not isinstance(self.rate_pole, jax.core.Tracer):
            p = np.asarray(self.rate_pole, float)
            if p.shape != () or not (0.0 <= p < 1.0):
                raise ValueError(f"sensor.rate_pole must be in [0, 1) (got {self.rate_pole!r})")

    def check_joints(self, n: int) -> None:
        for name in ("quantum", "noise_std", "rate_noise_std"):
            if getattr(self, name) is not None:
                check_shape(f"sensor.{name}", getattr(self, name), n)

    @property
    def ideal(self) -> bool:
        """True when the law sees the exact state (nothing to compute)."""
        return (self.quantum is None and self.noise_std is None and self.rate_noise_std is None
                and self.line == 0 and self.velocity == "measured")

    @property
    def noisy(self) -> bool:
        return self.noise_std is not None or self.rate_noise_std is not None


class SensorState(NamedTuple):
    q_line: Any  # (line + 1, n): measured q of samples k - line ... k - 1, k (newest last)
    qdot_line: Any
    q_prev: Any  # last position the rate estimator saw
    qdot_hat: Any  # last rate estimate


def quantise(q, quantum):
    """Encoder reading quantum * round(q / quantum), with the identity's derivative (straight-through);
    q itself where quantum is 0."""
    safe = jnp.where(quantum > 0, quantum, 1.0)
    reading = jnp.where(quantum > 0, safe * jnp.round(q / safe), q)
    return q + jax.lax.stop_gradient(reading - q)


def difference_rate(q, q_prev, qdot_hat_prev, pole, T):
    """Filtered backward difference v_k = p v_{k-1} + (1 - p)(q_k - q_{k-1})/T."""
    return pole * qdot_hat_prev + (1 - pole) * (q - q_prev) / T


def cast(sensor: Sensor, dtype) -> Sensor:
    """The sensor with its real parameters in ``dtype`` and the delay as an integer."""
    def one(path, x):
        return jnp.asarray(x, jnp.int32 if path[-1].name == "delay" else dtype)

    return jax.tree_util.tree_map_with_path(one, sensor)


def _encoder(sensor, q):
    return q if sensor.quantum is None else quantise(q, sensor.quantum)


def init(sensor: Sensor, q0, qdot0) -> SensorState:
    """Before the first sample the arm is taken to have rested at x0: the delay line holds its reading."""
    q_enc = _encoder(sensor, q0)
    fill = lambda x: jnp.broadcast_to(x, (sensor.line + 1,) + x.shape)
    return SensorState(fill(q_enc), fill(qdot0), q_enc, qdot0)


def standard_noise(key, k, n, dtype):
    """The standard-normal draws (position, rate) of sample k: ``normal(split(fold_in(key, k)))``."""
    kq, kr = jax.random.split(jax.random.fold_in(key, k))
    return jax.random.normal(kq, (n,), dtype), jax.random.normal(kr, (n,), dtype)


def noise_sequence(key, samples: int, n: int, dtype):
    """:func:`standard_noise` of samples 0 .. samples-1 at once, shape (samples, 2, n).

    The draws depend on the key and the sample only, not on the gains, so the
    rollout makes them before its scan: once per key, not once per rollout of
    a batch of gains.
    """
    return jax.vmap(lambda k: jnp.stack(standard_noise(key, k, n, dtype)))(jnp.arange(samples))


def measure(sensor: Sensor, state: SensorState, q, qdot, noise=None, T=None):
    """(q, q') as the law sees them at a sample, and the new sensor state.

    ``noise``: that sample's standard-normal draws, shape (2, n) (:func:`noise_sequence`), when the
    sensor is noisy.
    """
    q_m = _encoder(sensor, q)
    qdot_m = qdot
    if sensor.noisy:
        if sensor.noise_std is not None:
            q_m = q_m + sensor.noise_std * noise[0]
        if sensor.rate_noise_std is not None:
            qdot_m = qdot_m + sensor.rate_noise_std * noise[1]
    q_line, qdot_line = state.q_line, state.qdot_line
    if sensor.line:
        q_line = jnp.concatenate([q_line[1:], q_m[None]])
        qdot_line = jnp.concatenate([qdot_line[1:], qdot_m[None]])
        idx = sensor.line - sensor.delay
        q_m, qdot_m = q_line[idx], qdot_line[idx]
    q_prev, qdot_hat = state.q_prev, state.qdot_hat
    if sensor.velocity == "difference":
        qdot_m = difference_rate(q_m, q_prev, qdot_hat, sensor.rate_pole, T)
        q_prev, qdot_hat = q_m, qdot_m
    return q_m, qdot_m, SensorState(q_line, qdot_line, q_prev, qdot_hat)
