"""The identified arm's parameters: physically consistent by construction, and the linear ones the data see.

Per link, the inertial parameters enter the dynamics linearly as pi = (m, m c, I_o): the mass,
its first moment and the inertia about the joint frame's origin (10 numbers).  They are
physically consistent exactly when the pseudo-inertia

    J = [[Sigma, m c], [m c^T, m]],  Sigma = tr(I_o)/2 * 1 - I_o

is positive definite.  Per joint, viscous friction fv, Coulomb friction fc and armature
(reflected motor inertia) enter linearly too, and must not be negative.

A layout's ``coordinates`` say which of two parameterisations theta is.  ``"linear"``: theta is pi
itself; the directions the data cannot see are exactly flat there and Gauss-Newton converges in a
few steps, but nothing keeps the estimate physical (:func:`consistent` checks it).
``"log_cholesky"``: per link the log-Cholesky factor of J (J = L L^T, L lower triangular with a
positive diagonal: log of the diagonal and the six entries below it), per joint parameter its
square root (the value is the coordinate squared), so every real vector is a physical arm; that
map bends the flat directions into curved valleys, along which Gauss-Newton crawls.  The fit
(:mod:`jaxarm.identify.fit`) uses the first, :func:`nearest_consistent` between them, and the
second to finish.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxarm.plants.serial import SerialArm, joint_names

LINK_KEYS = ("m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz")  # pi of a link: m, m c, I_o
JOINT_KEYS = ("fv", "fc", "armature")
_TRIL = np.tril_indices(4, -1)
REGULARISE = 1e-2  # a point mass's pseudo-inertia is singular: its Sigma gets this times m (|c|^2 + 1 mm^2),
# an inertia of the order of a slender rod's, which the fit starts from and moves where the data say


class Spec(NamedTuple):
    """Which parameters are fitted: ``links`` (the inertial ones of every link), ``joints`` (a subset of
    :data:`JOINT_KEYS`, per joint), ``payload`` (the ten inertial parameters of a payload carried by the last
    link in some of the logs, in that link's joint frame: in those logs its pseudo-inertia adds to the last
    link's, so the logs without it tell the two apart)."""

    links: bool = True
    joints: tuple = JOINT_KEYS
    payload: bool = False


def pseudo_inertia(m, c, I_c):
    """J of a link of mass m, centre c and inertia I_c about c (all in its joint frame)."""
    eye = jnp.eye(3, dtype=jnp.result_type(m, float))
    I_o = I_c + m * (jnp.dot(c, c) * eye - jnp.outer(c, c))
    sigma = 0.5 * jnp.trace(I_o) * eye - I_o
    h = m * c
    return jnp.block([[sigma, h[:, None]], [h[None, :], jnp.reshape(m, (1, 1))]])


def from_pseudo_inertia(J):
    """(m, c, I_c) of a pseudo-inertia."""
    m = J[3, 3]
    h = J[:3, 3]
    sigma = J[:3, :3]
    eye = jnp.eye(3, dtype=J.dtype)
    I_o = jnp.trace(sigma) * eye - sigma
    c = h / m
    return m, c, I_o - m * (jnp.dot(c, c) * eye - jnp.outer(c, c))


def linear_of_pseudo(J):
    """pi (10,) of a pseudo-inertia: m, m c, and I_o's xx, xy, xz, yy, yz, zz."""
    sigma = J[:3, :3]
    I_o = jnp.trace(sigma) * jnp.eye(3, dtype=J.dtype) - sigma
    return jnp.stack([J[3, 3], J[0, 3], J[1, 3], J[2, 3], I_o[0, 0], I_o[0, 1], I_o[0, 2], I_o[1, 1], I_o[1, 2],
                      I_o[2, 2]])


def cholesky_coordinates(J) -> np.ndarray:
    """The 10 log-Cholesky coordinates of a positive-definite J (host, numpy)."""
    L = np.linalg.cholesky(np.asarray(J, float))
    return np.concatenate([np.log(np.diag(L)), L[_TRIL]])


def pseudo_of_coordinates(theta):
    d = jnp.exp(theta[:4])
    L = jnp.diag(d).at[_TRIL].set(theta[4:])
    return L @ L.T


class Layout(NamedTuple):
    """Where each fitted parameter sits in theta, and their names."""

    spec: Spec
    n: int
    names: tuple  # of the linear parameters, in order (LINK_KEYS per link, then JOINT_KEYS per joint)
    coordinates: str = "log_cholesky"  # or "linear": theta is pi

    @property
    def size(self) -> int:
        return len(self.names)

    @property
    def bodies(self) -> int:
        """Blocks of ten inertial parameters at the head of theta: the links' (if fitted), then the payload's."""
        return (self.n if self.spec.links else 0) + int(self.spec.payload)


COORDINATES = ("log_cholesky", "linear")


def layout(arm: SerialArm, spec: Spec = Spec(), coordinates: str = "log_cholesky") -> Layout:
    if coordinates not in COORDINATES:
        raise ValueError(f"coordinates: {coordinates!r}; accepted: {', '.join(COORDINATES)}")
    n = arm.n_joints
    joints = joint_names(arm)
    names = []
    if spec.links:
        names += [f"link{i + 1}.{k}" for i in range(n) for k in LINK_KEYS]
    if spec.payload:
        names += [f"payload.{k}" for k in LINK_KEYS]
    names += [f"{joints[j]}.{k}" for k in spec.joints for j in range(n)]
    return Layout(spec, n, tuple(names), coordinates)


def _joint_vector(arm, key, n):
    v = getattr(arm, key)
    return np.broadcast_to(np.asarray(0.0 if v is None else v, float), (n,))


def payload_in_joint_frame(arm: SerialArm, mass, com=(0.0, 0.0, 0.0), inertia=None):
    """A payload of ``mass`` at ``com`` with ``inertia`` about its centre (default: a point mass), both in
    the tool frame (as :func:`~jaxarm.plants.serial.add_payload` takes them), as (m, c, I_c) in the last
    link's joint frame, where the identification's payload parameters live."""
    R, p = np.asarray(arm._tool_rot(), float), np.asarray(arm._tool_pos(), float)
    I = np.zeros((3, 3)) if inertia is None else np.asarray(inertia, float)
    return float(mass), R @ np.asarray(com, float) + p, R @ I @ R.T


def payload_in_tool_frame(arm: SerialArm, pi10):
    """(mass, com, inertia about the centre) of a payload's linear parameters, in the tool frame (host)."""
    m, c, I_c = (np.asarray(x, float) for x in from_pseudo_inertia(jnp.asarray(_host_pseudo(pi10))))
    R, p = np.asarray(arm._tool_rot(), float), np.asarray(arm._tool_pos(), float)
    return float(m), R.T @ (c - p), R.T @ I_c @ R


PROJECTION_FLOOR = 1e-4  # a projected link's smallest second moment about its centre, per unit of its largest


class Projection(NamedTuple):
    """A nominal link that was not a physical body, and the physical one the fit starts from instead."""

    link: int  # 0-based
    what: str  # "mass" or "inertia"
    before: list  # the mass (kg), or the inertia about the centre (3, 3) in the joint frame (kg m^2)
    after: list

    def describe(self) -> str:
        if self.what == "mass":
            return (f"link {self.link + 1}: mass {self.before:g} kg is not positive; the fit starts from "
                    f"{self.after:g} kg")
        b, a = np.linalg.eigvalsh(np.asarray(self.before)), np.linalg.eigvalsh(np.asarray(self.after))
        change = np.max(np.abs(np.asarray(self.after) - np.asarray(self.before)))
        return (f"link {self.link + 1}: principal inertias {_fmt(b)} kg m^2 break the triangle inequality (no "
                f"body has them); projected to the nearest physical inertia about the same centre, principal "
                f"{_fmt(a)} kg m^2 (largest entry change {change:.3g} kg m^2)")


def _fmt(v):
    return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"


def physical(arm: SerialArm):
    """``arm`` with every link a physical body, and the :class:`Projection` of each link that was not (host).

    A link of mass <= 0 gets 1e-3 kg.  A link whose inertia about its centre breaks the triangle inequality
    (its second-moment matrix Sigma_c = tr(I_c)/2 1 - I_c has a negative eigenvalue) gets the nearest
    inertia that keeps it in the Frobenius norm of Sigma_c, mass and centre unchanged: Sigma_c's
    eigenvalues clipped at :data:`PROJECTION_FLOOR` of its largest, I_c = tr(Sigma_c) 1 - Sigma_c.  A
    semidefinite inertia (a point mass, a rod) is physical and kept: the fit's coordinates regularise it
    (:data:`REGULARISE`)."""
    mass = np.array(arm.mass, float)
    inertia = np.array(arm.inertia, float)
    out = []
    for i in range(arm.n_joints):
        if mass[i] <= 0:
            out.append(Projection(i, "mass", float(mass[i]), 1e-3))
            mass[i] = 1e-3
        I = 0.5 * (inertia[i] + inertia[i].T)
        sigma = 0.5 * np.trace(I) * np.eye(3) - I
        w, V = np.linalg.eigh(sigma)
        if w[0] < -1e-12 * max(abs(w[-1]), 1e-300):
            w = np.maximum(w, PROJECTION_FLOOR * max(w[-1], 1e-12))
            sigma = (V * w) @ V.T
            new = np.trace(sigma) * np.eye(3) - sigma
            out.append(Projection(i, "inertia", inertia[i].tolist(), new.tolist()))
            inertia[i] = new
    if not out:
        return arm, []
    return dataclasses.replace(arm, mass=jnp.asarray(mass), inertia=jnp.asarray(inertia)), out


def initial_theta(arm: SerialArm, lay: Layout, payload=None) -> np.ndarray:
    """theta of ``arm`` (a link without a positive-definite pseudo-inertia, a point mass, gets one by
    :data:`REGULARISE`, in either coordinates).  ``payload``: the nominal payload (m, c, I_c) in the last
    link's joint frame (:func:`payload_in_joint_frame`), where the layout has one; default a point mass
    of the last link's mass at the tool frame's origin."""
    if lay.spec.payload and payload is None:
        payload = payload_in_joint_frame(arm, max(float(arm.mass[-1]), 1e-3))
    if lay.coordinates == "linear":
        links = Layout(lay.spec._replace(joints=()), lay.n, (), "log_cholesky")
        pi = np.asarray(linear_of(jnp.asarray(initial_theta(arm, links, payload)), links))
        return np.concatenate([pi] + [_joint_vector(arm, k, lay.n) for k in lay.spec.joints])
    n = lay.n
    parts = []
    bodies = [(float(arm.mass[i]), np.asarray(arm.com[i], float), np.asarray(arm.inertia[i], float))
              for i in range(n)] if lay.spec.links else []
    if lay.spec.payload:
        bodies.append(tuple(payload))
    for m, c, I_c in bodies:
        c = np.asarray(c, float)
        J = np.array(pseudo_inertia(jnp.asarray(m), jnp.asarray(c), jnp.asarray(I_c, float)))
        if m <= 0:
            J[3, 3] = 1e-3
        if np.linalg.eigvalsh(J)[0] <= 1e-9 * max(np.trace(J), 1e-12):  # a point mass: no log-Cholesky factor
            J[:3, :3] += REGULARISE * max(m, 1e-3) * (c @ c + 1e-6) * np.eye(3)
        parts.append(cholesky_coordinates(J))
    for k in lay.spec.joints:
        parts.append(np.sqrt(np.maximum(_joint_vector(arm, k, n), 0.0)))
    return np.concatenate(parts) if parts else np.zeros(0)


def arm_of(theta, base: SerialArm, lay: Layout, nonnegative: bool = False, payload=0.0) -> SerialArm:
    """``base`` with the fitted parameters of ``theta`` (differentiable).  ``nonnegative``: friction and
    armature below zero (an estimate within its error of zero) become zero, as a SerialArm needs.
    ``payload`` (0 or 1, traced or not): whether the layout's payload rides on the last link, its
    pseudo-inertia added to the link's (both in the link's joint frame, so they add)."""
    n, i = lay.n, 0
    change = {}
    if lay.spec.links or lay.spec.payload:
        Js = []
        for _ in range(n if lay.spec.links else 0):
            Js.append(_pseudo(theta[i:i + 10], lay))
            i += 10
        if lay.spec.payload:
            if not lay.spec.links:
                dt = jnp.result_type(theta, float)
                Js = [pseudo_inertia(jnp.asarray(base.mass[k], dt), jnp.asarray(base.com[k], dt),
                                     jnp.asarray(base.inertia[k], dt)) for k in range(n)]
            Js[-1] = Js[-1] + payload * _pseudo(theta[i:i + 10], lay)
            i += 10
        ms, cs, Is = zip(*(from_pseudo_inertia(J) for J in Js))
        change.update(mass=jnp.stack(ms), com=jnp.stack(cs), inertia=jnp.stack(Is))
    for k in lay.spec.joints:
        v = theta[i:i + n] if lay.coordinates == "linear" else theta[i:i + n] ** 2
        change[k] = jnp.maximum(v, 0.0) if nonnegative else v
        i += n
    return dataclasses.replace(base, **change)


def linear_of(theta, lay: Layout):
    """The linear parameters (named by ``lay.names``) of ``theta`` (differentiable)."""
    if lay.coordinates == "linear":
        return theta
    i, out = 0, []
    for _ in range(lay.bodies):
        out.append(linear_of_pseudo(pseudo_of_coordinates(theta[i:i + 10])))
        i += 10
    out.append(theta[i:] ** 2)
    return jnp.concatenate(out)


def pseudo_of_linear(pi):
    """J of a link's pi (10,): the inverse of :func:`linear_of_pseudo`."""
    m, h = pi[0], pi[1:4]
    I_o = jnp.stack([jnp.stack([pi[4], pi[5], pi[6]]), jnp.stack([pi[5], pi[7], pi[8]]),
                     jnp.stack([pi[6], pi[8], pi[9]])])
    sigma = 0.5 * jnp.trace(I_o) * jnp.eye(3, dtype=I_o.dtype) - I_o
    return jnp.block([[sigma, h[:, None]], [h[None, :], jnp.reshape(m, (1, 1))]])


def _pseudo(theta10, lay: Layout):
    return pseudo_of_linear(theta10) if lay.coordinates == "linear" else pseudo_of_coordinates(theta10)


def consistent(pi, lay: Layout) -> bool:
    """Whether the linear parameters ``pi`` are a physical arm (host): every link's pseudo-inertia positive
    definite, friction and armature not negative."""
    pi = np.asarray(pi, float)
    links = 10 * lay.bodies
    return bool(np.all(np.isfinite(pi))) and bool(np.all(pi[links:] >= 0)) and all(
        np.linalg.eigvalsh(_host_pseudo(pi[10 * i:10 * i + 10]))[0] > 0 for i in range(lay.bodies))


@functools.lru_cache(maxsize=1)
def _basis() -> np.ndarray:
    """(10, 4, 4): a link's pseudo-inertia J = sum_k pi_k E_k."""
    return np.stack([np.asarray(pseudo_of_linear(jnp.asarray(e))) for e in np.eye(10)])


def _host_pseudo(pi10) -> np.ndarray:
    """J of a link's pi (10,), on the host."""
    return np.tensordot(np.asarray(pi10, float), _basis(), 1)


def nearest_consistent(target, F, lay: Layout, start) -> np.ndarray:
    """The physical arm's pi nearest ``target`` in the metric ``F`` (positive definite): the minimiser of
    (pi - target)^T F (pi - target) over positive-definite pseudo-inertias and non-negative friction and
    armature, a convex problem, solved on the host by a log-barrier path (Boyd and Vandenberghe, 11.3)
    from ``start``, a strictly consistent pi, to a duality gap below 1e-6 (the quadratic's units)."""
    target, F = np.asarray(target, float), np.asarray(F, float)
    links = lay.bodies
    E = _basis()
    j = slice(10 * links, len(target))
    m = 4 * links + (len(target) - 10 * links)  # the barrier's degree

    def pseudo(pi, i):
        return _host_pseudo(pi[10 * i:10 * i + 10])

    def barrier(pi):
        total = 0.0
        for i in range(links):
            w = np.linalg.eigvalsh(pseudo(pi, i))
            if w[0] <= 0:
                return np.inf
            total -= np.sum(np.log(w))
        if np.any(pi[j] <= 0):
            return np.inf
        return total - np.sum(np.log(pi[j]))

    def phi(pi, t):
        d = pi - target
        return t * float(d @ F @ d) + barrier(pi)

    pi = np.asarray(start, float).copy()
    if not np.isfinite(barrier(pi)):
        raise ValueError("nearest_consistent: start is not strictly consistent")
    d = pi - target
    t = m / max(float(d @ F @ d), 1e-12)
    while True:
        for _ in range(100):  # centring: Newton with backtracking
            g = 2 * t * (F @ (pi - target))
            H = 2 * t * F
            for i in range(links):
                X = np.einsum("ab,kbc->kac", np.linalg.inv(pseudo(pi, i)), E)  # J^-1 E_k
                k = slice(10 * i, 10 * i + 10)
                g[k] -= np.einsum("kaa->k", X)
                H[k, k] += np.einsum("kab,lba->kl", X, X)
            g[j] -= 1 / pi[j]
            H[j, j] += np.diag(1 / pi[j] ** 2)
            step = -np.linalg.solve(H, g)
            decrement = float(-g @ step)
            if decrement < 1e-10:
                break
            s, f0 = 1.0, phi(pi, t)
            while phi(pi + s * step, t) > f0 - 0.25 * s * decrement and s > 1e-12:
                s *= 0.5
            pi = pi + s * step
        if m / t < 1e-6:
            return pi
        t *= 10


def theta_of_linear(pi, lay: Layout) -> np.ndarray:
    """log-Cholesky theta of a strictly consistent ``pi`` (host)."""
    pi = np.asarray(pi, float)
    links = lay.bodies
    parts = [cholesky_coordinates(_host_pseudo(pi[10 * i:10 * i + 10])) for i in range(links)]
    return np.concatenate(parts + [np.sqrt(np.maximum(pi[10 * links:], 0.0))])


def scales(arm: SerialArm, lay: Layout, pi_nom) -> np.ndarray:
    """A magnitude per linear parameter: the total mass, mass x reach, mass x reach^2; friction and armature
    in the same units per rad."""
    m = float(np.sum(np.asarray(arm.mass, float)))
    reach = float(np.sum(np.linalg.norm(np.asarray(arm.origin_pos, float), axis=1))) + 0.1
    out = []
    for _ in range(lay.bodies):
        out += [m] + [m * reach] * 3 + [m * reach ** 2] * 6
    out += [m * reach ** 2] * (len(lay.spec.joints) * lay.n)
    return np.maximum(np.asarray(out), np.abs(pi_nom) * 0.1)


def regressor(arm: SerialArm, lay: Layout, pi, q, qd, qdd, payload=0.0):
    """(N n, P): the identification regressor Y, d tau / d pi at each sample (tau = Y pi: the gravity,
    friction and armature parameters included), at the linear parameters ``pi`` (any: tau is linear in
    them, so the Jacobian is exact); ``payload``: whether the layout's payload rides on the last link."""

    def tau(p, qk, qdk, qddk):
        return arm_of(p, arm, lay, payload=payload).inverse_dynamics(qk, qdk, qddk)

    Y = jax.vmap(jax.jacfwd(tau), in_axes=(None, 0, 0, 0))(pi, q, qd, qdd)  # (N, n, P)
    return Y.reshape(-1, Y.shape[-1])
