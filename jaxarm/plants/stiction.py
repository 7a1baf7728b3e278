"""Coulomb friction with stiction, regularised as a soft constraint: MuJoCo's ``frictionloss``.

A joint with dry friction fc either slides, and friction opposes it with fc, or sticks, and
friction holds it with whatever torque up to fc that takes.  Written as a soft constraint (Todorov,
"Convex and analytically-invertible dynamics with contacts and constraints", ICRA 2014; MuJoCo's
``frictionloss``), the friction torque of joint i is

    F_i = fc_i sat(z_i / (R_i fc_i)),   z_i = q''_i + B q'_i,   sat(x) = max(-1, min(1, x)),

where the reference acceleration -B q'_i is what would stop the joint in about 1/B seconds and R_i
(rad/s^2 per N m) is the constraint's compliance: within the band |z_i| < R_i fc_i the joint sticks,
softly (F_i = z_i / R_i), outside it slides (F_i = fc_i sign z_i).  F depends on the acceleration,
so forward dynamics solves

    M(q) q'' + F(q', q'') = rhs         (rhs = u - V - G - F_v q' - tau_d)

for q'': the optimality condition of minimising 1/2 (q'' - a0)^T M (q'' - a0) + sum_i h_i(z_i), h_i
the Huber function of R_i and fc_i, a strictly convex problem with one solution.  It is found by
Newton's method with a line search (:func:`solve`), a fixed number of passes (differentiable, one
program for every state).

MuJoCo's defaults (solref 0.02 1, solimp 0.9 0.95 ...): B = 2 / (0.95 x 0.02) = 105.26 /s and
R_i = (1 - 0.9) / 0.9 x (M(0)^-1)_ii, the joint's inverse inertia at the reference pose
(``dof_invweight0``).  With those, the solution equals MuJoCo's constraint solver's to rounding
(tests/test_stiction.py).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxarm.linalg import cholesky_solve

RATE = 2.0 / (0.95 * 0.02)  # B, 1/s: MuJoCo's 2 / (dmax timeconst) at solimp dmax 0.95, solref timeconst 0.02 s
IMPEDANCE = 0.9  # MuJoCo's solimp d0: R = (1 - d) / d x the inverse inertia at the reference pose
ITERATIONS = 8  # Newton passes: 1-4 reach the solution from the frictionless guess in the tests' states
STEPS = 6  # step lengths tried per pass: 1, 1/2, ..., 1/32
MODELS = ("tanh", "stiction")


def default_compliance(mass_matrix_at_zero):
    """R (n,) of MuJoCo's defaults: (1 - d)/d times the diagonal of M(0)^-1."""
    n = mass_matrix_at_zero.shape[0]
    inv_diag = jnp.diagonal(jax.vmap(lambda e: cholesky_solve(mass_matrix_at_zero, e))(
        jnp.eye(n, dtype=mass_matrix_at_zero.dtype)))
    return (1.0 - IMPEDANCE) / IMPEDANCE * inv_diag


def torque(qdot, qddot, fc, rate, compliance):
    """F (n,): the friction torque at velocity ``qdot`` and acceleration ``qddot`` (the module docstring)."""
    z = qddot + rate * qdot
    fc = jnp.abs(fc)  # the law holds the magnitude only (see solve)
    return jnp.clip(z / compliance, -fc, fc)


def solve(M, rhs, qdot, fc, rate, compliance, iterations: int = ITERATIONS):
    """q'' solving M q'' + F(q', q'') = rhs (the module docstring), M symmetric positive definite.

    Newton's method on the convex cost c(a) = 1/2 a^T M a - a^T rhs + sum_i h_i(a_i + B q'_i), from the
    frictionless acceleration: the Hessian M + diag(sticking / R) of the current sets, and of the steps
    1, 1/2, ..., 1/32 along its direction the one of least cost, so the cost falls at every pass (the
    full step alone, the plain active-set iteration, can cycle between two sets).

    Its derivatives are the solution's, by the implicit function theorem (:func:`_solve_jvp`), not those of the
    Newton passes: one solve per tangent instead of a tangent through every pass and line search (an
    identification's Jacobian of 100 tangents cost 3.7 times as much through the passes)."""
    return _solve(int(iterations), M, rhs, qdot, fc, rate, compliance)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _solve(iterations, M, rhs, qdot, fc, rate, compliance):
    dtype = jnp.result_type(M, rhs)
    # |fc|: the law depends on the magnitude only, and a fit in linear coordinates may pass through a negative
    # value, where clip's bounds would cross and the friction become a constant torque with no pull back
    fc = jnp.broadcast_to(jnp.abs(jnp.asarray(fc, dtype)), rhs.shape)
    v = rate * qdot
    width = compliance * fc  # the band of z within which a joint sticks
    steps = 0.5 ** jnp.arange(STEPS, dtype=dtype)

    def cost(a):
        z = a + v
        huber = jnp.where(jnp.abs(z) < width, 0.5 * z * z / compliance, fc * jnp.abs(z) - 0.5 * compliance * fc * fc)
        return 0.5 * a @ (M @ a) - a @ rhs + jnp.sum(huber)

    def step(_, a):
        z = a + v
        stick = jnp.where(jnp.abs(z) < width, 1.0 / compliance, 0.0)
        g = M @ a - rhs + jnp.clip(z / compliance, -fc, fc)
        d = -cholesky_solve(M + jnp.diag(stick), g)
        costs = jax.vmap(lambda t: cost(a + t * d))(steps)
        return a + steps[jnp.argmin(costs)] * d

    return jax.lax.fori_loop(0, iterations, step, cholesky_solve(M, rhs))  # from the frictionless acceleration


@_solve.defjvp
def _solve_jvp(iterations, primals, tangents):
    """The tangent of the solution a of g(a) = M a - rhs + F(a) = 0: dg = 0 gives
    (M + diag(sticking / R)) da = drhs - dM a - dF|a, where a sticking joint's F = z / R moves with
    dz|a = dB q' + B dq' and with dR (-z dR / R^2), and a sliding one's F = sign(z) |fc| with d|fc|.  On the
    band's edge (measure zero) the sliding side is taken."""
    M, rhs, qdot, fc, rate, compliance = primals
    dM, drhs, dqdot, dfc, drate, dR = tangents
    a = _solve(iterations, M, rhs, qdot, fc, rate, compliance)
    bc = lambda x: jnp.broadcast_to(jnp.asarray(x, a.dtype), a.shape)  # noqa: E731  (a scalar or (n,) to (n,))
    fc, R = bc(fc), bc(compliance)
    z = a + rate * qdot
    stick = jnp.abs(z) < R * jnp.abs(fc)
    dF_fixed = jnp.where(stick, (bc(drate) * qdot + rate * bc(dqdot)) / R - z * bc(dR) / (R * R),
                         jnp.sign(z) * jnp.sign(fc) * bc(dfc))
    K = M + jnp.diag(jnp.where(stick, 1.0 / R, 0.0))
    da = cholesky_solve(K, bc(drhs) - dM @ a - dF_fixed)
    return a, da
