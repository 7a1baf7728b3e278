"""Rigid-body dynamics of any serial chain of revolute and prismatic joints.

:class:`SerialArm` is a plant (the :class:`~jaxarm.arm.RigidArm` methods) for
an n-joint open chain, in pure JAX: differentiable and vmappable over every
parameter (a payload is a change of the last link's mass, centre of mass and
inertia, :func:`add_payload`).  Each joint i has a frame fixed to link i;
``origin_rot[i]``, ``origin_pos[i]`` place it in the frame of joint i - 1 (the
base for i = 0) at q_i = 0, and the joint turns about (or slides along) the
unit ``axis[i]`` of its own frame.  Link i's mass, centre of mass and inertia
about the centre of mass are given in that frame.  This is the URDF model of a
chain (:func:`from_urdf`); Denavit-Hartenberg tables map onto it (:func:`from_dh`).

The algorithms (loops over links unrolled at trace time, so a batch of
rollouts stays one fused program):

- inverse dynamics tau = M(q) q'' + V(q, q') + G(q) by the recursive
  Newton-Euler algorithm (Luh, Walker & Paul 1980; the outward recursion of
  velocities and accelerations, the inward one of forces and moments, gravity
  as an upward acceleration of the base);
- M(q) by the composite-rigid-body algorithm (Walker & Orin 1982, method 3;
  Featherstone, *Rigid Body Dynamics Algorithms*, 2008, Sec. 6.2): the inertia
  of links i..n-1 as one body, carried inward frame by frame, and the force it
  needs for a unit acceleration of joint i projected on joints i, i-1, ..., 0
  (:meth:`SerialArm.mass_matrix_rnea` keeps method 1, M column by column from
  the recursion with q' = 0, g = 0, q'' = e_j, as a cross-check);
- forward dynamics by a Cholesky solve of M(q) q'' = u - N(q, q') - tau_d,
  written out entry by entry for the n of the chain (no library call per
  rollout, so a batch of them is elementwise arithmetic).

Friction is the book's F_v q' + F_d(q') (Table 3.4-1), and ``armature`` adds
the reflected rotor inertia r^-2 J_m of each joint's motor to diag M (3.4-52).
The Coulomb part F_d is ``fc tanh(q'/fc_width)`` (``fc_model="tanh"``), or dry
friction with stiction as a soft constraint, MuJoCo's ``frictionloss``
(``fc_model="stiction"``: :mod:`jaxarm.plants.stiction`), which depends on q''
too, so that forward dynamics solves for it.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxarm.plants import stiction
from jaxarm._pytree import check_finite, check_positive, check_shape, is_concrete, pytree_dataclass
from jaxarm.arm import RigidArm
from jaxarm.linalg import cholesky_solve
from jaxarm.trig import sincos

JOINT_TYPES = ("revolute", "prismatic")
STANDARD_GRAVITY = 9.80665


def _cross(a, b):
    return jnp.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


# 3-vector and 3x3 products written out: under vmap, jnp's @ on such small operands becomes a batched
# matrix product that XLA's CPU backend runs as a library call per op, outside the fused elementwise
# loops; written out, a link's whole recursion fuses.
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _mv(A, v):
    """A v."""
    return jnp.stack([A[i, 0] * v[0] + A[i, 1] * v[1] + A[i, 2] * v[2] for i in range(3)])


def _mtv(A, v):
    """A^T v."""
    return jnp.stack([A[0, i] * v[0] + A[1, i] * v[1] + A[2, i] * v[2] for i in range(3)])


def _mm(A, B):
    """A B."""
    return jnp.stack([jnp.stack([A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j] for j in range(3)])
                      for i in range(3)])


def _outer(a, b):
    return jnp.stack([jnp.stack([a[i] * b[j] for j in range(3)]) for i in range(3)])


# The same with None for a vector known to be zero (the base's rotation, gravity alone, the last link's
# child): a term with a zero factor is left out of the program rather than computed and added.
def _sum0(*xs):
    xs = [x for x in xs if x is not None]
    if not xs:
        return None
    out = xs[0]
    for x in xs[1:]:
        out = out + x
    return out


def _cross0(a, b):
    return None if a is None or b is None else _cross(a, b)


def _scale0(s, v):
    return None if v is None else s * v


def _mv0(A, v):
    return None if v is None else _mv(A, v)


def _mtv0(A, v):
    return None if v is None else _mtv(A, v)


def _rotation(axis, angle):
    """Rodrigues' rotation by ``angle`` about the unit ``axis``."""
    x, y, z = axis[0], axis[1], axis[2]
    s, c = sincos(angle)  # plain arithmetic: XLA's CPU sin/cos would keep the batch loops scalar
    v = 1 - c
    return jnp.stack([
        jnp.stack([c + x * x * v, x * y * v - z * s, x * z * v + y * s]),
        jnp.stack([y * x * v + z * s, c + y * y * v, y * z * v - x * s]),
        jnp.stack([z * x * v - y * s, z * y * v + x * s, c + z * z * v]),
    ])


@pytree_dataclass(static=("joints", "name", "joint_names", "fc_model"))
class SerialArm(RigidArm):
    """An open chain of ``len(joints)`` revolute or prismatic joints (see the module docstring).

    origin_rot (n, 3, 3), origin_pos (n, 3): joint frame i in frame i - 1 at q_i = 0
    axis (n, 3): unit joint axis in joint frame i
    mass (n,), com (n, 3), inertia (n, 3, 3): link i about its centre of mass, joint frame i
    gravity_vector (3,): gravitational acceleration in the base frame, m/s^2
    fv, fc, fc_width: viscous and (smoothed) Coulomb friction per joint, as :class:`~jaxarm.TwoLinkArm`
    fc_model: "tanh" (fc tanh(q'/fc_width)) or "stiction" (static); fc_rate (1/s), fc_compliance (n,) or None:
    the stiction model's B and R (:mod:`jaxarm.plants.stiction`; defaults MuJoCo's, R from M(0))
    armature (n,): reflected motor inertia added to diag M, kg m^2 (or kg for a prismatic joint)
    tool_rot (3, 3), tool_pos (3,): the end-effector (flange) frame in the last joint's frame
    joints: ("revolute" | "prismatic", ...) (static); name: a label (static)
    joint_names: each joint's name (static; a URDF's, else () and :func:`joint_names` says joint1..n)
    """

    origin_rot: Any
    origin_pos: Any
    axis: Any
    mass: Any
    com: Any
    inertia: Any
    gravity_vector: Any = (0.0, 0.0, -STANDARD_GRAVITY)
    fv: Any = 0.0
    fc: Any = None
    fc_width: float = 0.01
    armature: Any = 0.0
    tool_rot: Any = None
    tool_pos: Any = None
    joints: tuple = ()
    name: str = "serial arm"
    joint_names: tuple = ()
    fc_model: str = "tanh"
    fc_rate: Any = stiction.RATE
    fc_compliance: Any = None

    def __post_init__(self):
        _validate(self)

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    # --- kinematics -------------------------------------------------------
    def _local(self, i, qi):
        """(R, p): joint frame i in frame i - 1 at q_i."""
        R0, p0 = self.origin_rot[i], self.origin_pos[i]
        if self.joints[i] == "revolute":
            return _mm(R0, _rotation(self.axis[i], qi)), p0
        return R0, p0 + _mv(R0, self.axis[i] * qi)

    def forward_kinematics(self, q):
        """Every joint frame in the base frame: (R (n, 3, 3), p (n, 3))."""
        R, p = jnp.eye(3, dtype=jnp.result_type(q, float)), jnp.zeros(3, jnp.result_type(q, float))
        Rs, ps = [], []
        for i in range(self.n_joints):
            Ri, pi = self._local(i, q[i])
            p = p + R @ pi
            R = R @ Ri
            Rs.append(R)
            ps.append(p)
        return jnp.stack(Rs), jnp.stack(ps)

    def end_effector(self, q):
        """(R, p) of the tool frame in the base frame."""
        Rs, ps = self.forward_kinematics(q)
        return Rs[-1] @ self._tool_rot(), ps[-1] + Rs[-1] @ self._tool_pos()

    def _tool_rot(self):
        return jnp.eye(3) if self.tool_rot is None else self.tool_rot

    def _tool_pos(self):
        return jnp.zeros(3) if self.tool_pos is None else self.tool_pos

    # --- dynamics ---------------------------------------------------------
    def rnea(self, q, qdot, qddot, gravity: bool = True):
        """Joint forces M q'' + V(q, q') (+ G(q)) by the recursive Newton-Euler algorithm (no friction).

        ``qdot`` or ``qddot`` None: zero, and the terms it would enter are left out of the program (the
        gravity of a PD-gravity law, evaluated every sample, needs no velocity or acceleration terms)."""
        n = self.n_joints
        dtype = jnp.result_type(q, self.mass, *(x for x in (qdot, qddot) if x is not None))
        w = dw = None  # None: a vector known to be zero (the base does not turn)
        # the base accelerates upwards: gravity on every link
        a = -jnp.asarray(self.gravity_vector, dtype) if gravity else None
        local, forces, moments = [], [], []
        for i in range(n):
            R, p = self._local(i, q[i])
            z = self.axis[i]
            wz = None if qdot is None else z * qdot[i]
            zqdd = None if qddot is None else z * qddot[i]
            a = _mtv0(R, _sum0(a, _cross0(dw, p), _cross0(w, _cross0(w, p))))
            w_in, dw_in = _mtv0(R, w), _mtv0(R, dw)
            if self.joints[i] == "revolute":
                w = _sum0(w_in, wz)
                dw = _sum0(dw_in, zqdd, _cross0(w_in, wz))
            else:
                w, dw = w_in, dw_in
                a = _sum0(a, _scale0(2, _cross0(w, wz)), zqdd)
            c, m, inertia = self.com[i], self.mass[i], self.inertia[i]
            ac = _sum0(a, _cross0(dw, c), _cross0(w, _cross0(w, c)))
            forces.append(_scale0(m, ac))
            moments.append(_sum0(_mv0(inertia, dw), _cross0(w, _mv0(inertia, w))))
            local.append((R, p))
        f = nm = None
        tau = [None] * n
        for i in reversed(range(n)):
            if i + 1 < n:
                R_child, p_child = local[i + 1]
                f_child, n_child = _mv0(R_child, f), _mv0(R_child, nm)
            else:  # the last link has no child
                p_child = f_child = n_child = None
            f = _sum0(forces[i], f_child)
            nm = _sum0(moments[i], n_child, _cross0(self.com[i], forces[i]), _cross0(p_child, f_child))
            v = nm if self.joints[i] == "revolute" else f
            tau[i] = jnp.zeros((), dtype) if v is None else _dot(v, self.axis[i])
        return jnp.stack(tau).astype(dtype)

    def _armature(self, dtype):
        return jnp.broadcast_to(jnp.asarray(self.armature, dtype), (self.n_joints,))

    def mass_matrix(self, q):
        """M(q) by the composite-rigid-body algorithm, plus the armature on the diagonal."""
        n = self.n_joints
        dtype = jnp.result_type(q, self.mass)
        eye = jnp.eye(3, dtype=dtype)
        local = [self._local(i, q[i]) for i in range(n)]
        # composite body of links i..n-1 about the origin of frame i: mass m, first moment h = m c, inertia I
        m = h = I = None
        M = [[None] * n for _ in range(n)]
        for i in reversed(range(n)):
            c, mi = self.com[i], self.mass[i]
            Ii = self.inertia[i] + mi * (_dot(c, c) * eye - _outer(c, c))
            if m is None:
                m, h, I = mi, mi * c, Ii
            else:  # the composite of links i+1.. moved from frame i+1 into frame i
                R, p = local[i + 1]
                hr = _mv(R, h)
                I = Ii + _mm(_mm(R, I), R.T) + 2 * _dot(p, hr) * eye - _outer(hr, p) - _outer(p, hr) \
                    + m * (_dot(p, p) * eye - _outer(p, p))
                h = mi * c + hr + m * p
                m = mi + m
            z = self.axis[i]
            if self.joints[i] == "revolute":  # force (f, moment about the origin) for a unit rotation rate of i
                f, nm = _cross(z, h), _mv(I, z)
            else:
                f, nm = m * z, _cross(h, z)
            for j in range(i, -1, -1):
                if j < i:  # carry the force into frame j
                    R, p = local[j + 1]
                    f = _mv(R, f)
                    nm = _mv(R, nm) + _cross(p, f)
                M[i][j] = _dot(nm if self.joints[j] == "revolute" else f, self.axis[j])
        M = jnp.stack([jnp.stack([M[max(i, j)][min(i, j)] for j in range(n)]) for i in range(n)])
        return M + jnp.diag(self._armature(dtype))

    def mass_matrix_rnea(self, q):
        """M(q) column by column by Newton-Euler (Walker & Orin method 1): a slower cross-check."""
        dtype = jnp.result_type(q, self.mass)
        zeros = jnp.zeros(self.n_joints, dtype)
        cols = jax.vmap(lambda e: self.rnea(q, zeros, e, gravity=False))(jnp.eye(self.n_joints, dtype=dtype))
        M = cols.T
        M = 0.5 * (M + M.T)  # symmetric to rounding
        return M + jnp.diag(self._armature(dtype))

    def coriolis(self, q, qdot):
        return self.rnea(q, qdot, None, gravity=False)

    def gravity(self, q):
        return self.rnea(q, None, None, gravity=True)

    def nonlinear(self, q, qdot):
        """N = V + F + G in one Newton-Euler pass (the stiction model's F at q'' = 0)."""
        return self.rnea(q, qdot, None, gravity=True) + self.friction(qdot)

    @property
    def _stiction(self) -> bool:
        return self.fc_model == "stiction" and self.fc is not None

    def friction(self, qdot, qddot=None):
        """F_v q' + F_d: the Coulomb part fc tanh(q'/fc_width), or the stiction model's at ``qddot`` (default 0)."""
        if not self._stiction:
            return super().friction(qdot)
        acc = jnp.zeros_like(qdot) if qddot is None else qddot
        return self.fv * qdot + stiction.torque(qdot, acc, self.fc, self.fc_rate, self.compliance())

    def compliance(self):
        """The stiction model's R (n,): ``fc_compliance``, or MuJoCo's default from M(0)."""
        if self.fc_compliance is not None:
            return self.fc_compliance
        return stiction.default_compliance(self.mass_matrix(jnp.zeros(self.n_joints, jnp.result_type(self.mass, float))))

    def resolved(self):
        """This arm with the stiction model's default R computed once (a rollout then does not recompute M(0))."""
        if not self._stiction or self.fc_compliance is not None:
            return self
        import dataclasses

        return dataclasses.replace(self, fc_compliance=self.compliance())

    def constant_inertia(self):
        """diag M at q = 0: the nominal joint inertias of the decoupled model (no constant part in general)."""
        return jnp.diag(self.mass_matrix(jnp.zeros(self.n_joints, jnp.result_type(self.mass))))

    def forward_dynamics(self, q, qdot, u, tau_d=0.0):
        """q'' = M^-1 (u - N - tau_d), M by its Cholesky factor; with stiction, the solution of
        M q'' + F(q', q'') = u - V - G - F_v q' - tau_d (:func:`jaxarm.plants.stiction.solve`)."""
        if self._stiction:
            rhs = self.input_gain() * u - self.rnea(q, qdot, None, gravity=True) - self.fv * qdot - tau_d
            return stiction.solve(self.mass_matrix(q), rhs, qdot, self.fc, self.fc_rate, self.compliance())
        rhs = self.input_gain() * u - self.nonlinear(q, qdot) - tau_d
        return cholesky_solve(self.mass_matrix(q), rhs)

    def inverse_dynamics(self, q, qdot, qddot, tau_d=0.0):
        dtype = jnp.result_type(q, qddot, self.mass)
        tau = self.rnea(q, qdot, qddot, gravity=True) + self._armature(dtype) * qddot + self.friction(qdot, qddot)
        return (tau + tau_d) / self.input_gain()

    def kinetic_energy(self, q, qdot):
        return 0.5 * qdot @ self.mass_matrix(q) @ qdot

    def potential_energy(self, q):
        Rs, ps = self.forward_kinematics(q)
        centres = ps + jnp.einsum("nij,nj->ni", Rs, self.com)
        return -jnp.sum(self.mass * (centres @ jnp.asarray(self.gravity_vector, centres.dtype)))

    def gravity_bound(self, samples: int = 512, seed: int = 0):
        """A sampled estimate of max |G_i(q)| (the exact bound of Table 2.3-1 has no closed form here)."""
        qs = jax.random.uniform(jax.random.PRNGKey(seed), (samples, self.n_joints), minval=-math.pi, maxval=math.pi)
        return jnp.max(jnp.abs(jax.vmap(self.gravity)(qs)), axis=0)


def add_payload(arm: SerialArm, mass, com=(0.0, 0.0, 0.0), inertia=None) -> SerialArm:
    """The arm carrying a rigid payload on its last link: ``mass`` (kg) at ``com`` in the tool frame,
    with ``inertia`` (3, 3) about its own centre (default: a point mass).  Differentiable and
    vmappable in ``mass``; a negative mass removes one (down to the last link's own)."""
    import dataclasses

    dtype = jnp.result_type(arm.mass, float)
    m_l, c_l, I_l = arm.mass[-1], arm.com[-1], arm.inertia[-1]
    c_p = arm._tool_rot() @ jnp.asarray(com, dtype) + arm._tool_pos()
    I_p = jnp.zeros((3, 3), dtype) if inertia is None else arm._tool_rot() @ jnp.asarray(inertia, dtype) @ arm._tool_rot().T
    m = m_l + mass
    c = (m_l * c_l + mass * c_p) / m

    def shift(I, mm, r):  # parallel axis: about c instead of the body's own centre
        d = r - c
        return I + mm * (jnp.dot(d, d) * jnp.eye(3, dtype=dtype) - jnp.outer(d, d))

    I_new = shift(I_l, m_l, c_l) + shift(I_p, mass, c_p)
    new = object.__new__(SerialArm)
    for f in dataclasses.fields(SerialArm):
        object.__setattr__(new, f.name, getattr(arm, f.name))
    object.__setattr__(new, "mass", jnp.asarray(arm.mass, dtype).at[-1].set(m))
    object.__setattr__(new, "com", jnp.asarray(arm.com, dtype).at[-1].set(c))
    object.__setattr__(new, "inertia", jnp.asarray(arm.inertia, dtype).at[-1].set(I_new))
    return new


# --------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------

def _validate(arm: SerialArm) -> None:
    joints = arm.joints
    if not isinstance(joints, tuple) or not joints or any(j not in JOINT_TYPES for j in joints):
        raise ValueError(f"joints must be a non-empty tuple of {JOINT_TYPES} (got {joints!r})")
    n = len(joints)
    names = arm.joint_names
    if not isinstance(names, tuple) or (names and (len(names) != n or len(set(names)) != n
                                                    or not all(isinstance(x, str) and x for x in names))):
        raise ValueError(f"joint_names must be () or {n} distinct names, one per joint (got {names!r})")
    shapes = {"origin_rot": (n, 3, 3), "origin_pos": (n, 3), "axis": (n, 3), "mass": (n,), "com": (n, 3),
              "inertia": (n, 3, 3)}
    for name, shape in shapes.items():
        v = getattr(arm, name)
        if np.shape(v) != shape:
            raise ValueError(f"{name} must have shape {shape} for {n} joints (got {np.shape(v)})")
        check_finite(name, v)
    if np.shape(arm.gravity_vector) != (3,):
        raise ValueError(f"gravity_vector must have shape (3,) (got {np.shape(arm.gravity_vector)})")
    check_finite("gravity_vector", arm.gravity_vector)
    for name in ("fv", "armature"):
        check_shape(name, getattr(arm, name), n)
        check_positive(name, getattr(arm, name), allow_zero=True)
    if arm.fc is not None:
        check_shape("fc", arm.fc, n)
        check_positive("fc", arm.fc, allow_zero=True)
    check_positive("fc_width", arm.fc_width)
    if arm.fc_model not in stiction.MODELS:
        raise ValueError(f"fc_model must be one of {stiction.MODELS} (got {arm.fc_model!r})")
    check_positive("fc_rate", arm.fc_rate)
    if arm.fc_compliance is not None:
        check_shape("fc_compliance", arm.fc_compliance, n)
        check_positive("fc_compliance", arm.fc_compliance)
    if (arm.tool_rot is None) != (arm.tool_pos is None):
        raise ValueError("tool_rot and tool_pos must be given together")
    if arm.tool_rot is not None and (np.shape(arm.tool_rot) != (3, 3) or np.shape(arm.tool_pos) != (3,)):
        raise ValueError(f"tool_rot must have shape (3, 3) and tool_pos (3,) (got {np.shape(arm.tool_rot)}, "
                         f"{np.shape(arm.tool_pos)})")
    if not all(is_concrete(getattr(arm, k)) for k in shapes):
        return
    R = np.asarray(arm.origin_rot, float)
    err = np.max(np.abs(np.einsum("nij,nkj->nik", R, R) - np.eye(3)), axis=(1, 2))
    if np.any(err > 1e-6) or np.any(np.linalg.det(R) < 0):
        i = int(np.argmax(err))
        raise ValueError(f"origin_rot[{i}] must be a rotation matrix (orthonormal, det +1)")
    ax = np.asarray(arm.axis, float)
    if np.any(np.abs(np.linalg.norm(ax, axis=1) - 1) > 1e-6):
        i = int(np.argmax(np.abs(np.linalg.norm(ax, axis=1) - 1)))
        raise ValueError(f"axis[{i}] must be a unit vector (got {ax[i].tolist()})")
    m = np.asarray(arm.mass, float)
    if np.any(m < 0):
        i = int(np.argmin(m))
        raise ValueError(f"mass[{i}] must be in [0, inf) kg (got {m[i]})")
    inertia = np.asarray(arm.inertia, float)
    unusual = []
    for i in range(n):
        I = inertia[i]
        scale = max(np.max(np.abs(I)), 1e-12)
        if np.max(np.abs(I - I.T)) > 1e-9 * scale:
            raise ValueError(f"inertia[{i}] must be symmetric (got {I.tolist()})")
        ev = np.linalg.eigvalsh(I)
        if ev[0] < -1e-9 * scale:
            raise ValueError(f"inertia[{i}] must be positive semidefinite (eigenvalues {ev.tolist()})")
        if m[i] == 0:
            unusual.append(f"link {i + 1} has no mass")
        if ev[0] <= 1e-12 * scale and np.max(np.abs(I)) > 0:
            unusual.append(f"link {i + 1}'s inertia is only semidefinite")
        ev = np.sort(ev)
        if ev[0] + ev[1] < ev[2] * (1 - 1e-9) and ev[2] > 0:
            unusual.append(f"link {i + 1}'s principal inertias {np.round(ev, 6).tolist()} break the triangle "
                           "inequality (no rigid body has them)")
    # the mass matrix must be positive definite where the chain can go
    rng = np.random.default_rng(0)
    qs = np.concatenate([np.zeros((1, n)), rng.uniform(-np.pi, np.pi, size=(4, n))])
    with jax.ensure_compile_time_eval():
        for q in qs:
            M = np.asarray(arm.mass_matrix(jnp.asarray(q)), float)
            ev = np.linalg.eigvalsh(M)
            if not ev[0] > 1e-12 * max(ev[-1], 1e-300):
                raise ValueError(f"the chain's mass matrix is singular at q = {np.round(q, 3).tolist()} "
                                 f"(eigenvalues {ev.tolist()}): a joint moves no mass; give the links mass "
                                 "or inertia, or an armature")
    if unusual:
        warnings.warn(f"{arm.name}: " + "; ".join(unusual) + " (accepted: the mass matrix is positive definite)",
                      stacklevel=3)


def joint_names(plant) -> tuple:
    """The names of ``plant``'s joints: a URDF arm's own, else joint1 .. jointn (what the export writes)."""
    names = tuple(getattr(plant, "joint_names", ()) or ())
    return names if names else tuple(f"joint{i + 1}" for i in range(plant.n_joints))
