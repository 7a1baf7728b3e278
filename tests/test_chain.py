"""General serial-chain dynamics: against the two-link closed form, Pinocchio, and physics."""

import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxarm as ja
from jaxarm import chain, models


@pytest.fixture(autouse=True, scope="module")
def f64():
    ja.enable_float64()


def quiet_puma(**kw):
    return models.puma560(quiet=True, **kw)


ARMS = {"puma560": quiet_puma, "panda": models.panda}


def states(n, k, seed=0):
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-np.pi, np.pi, n), rng.uniform(-2, 2, n), rng.uniform(-5, 5, n)) for _ in range(k)]


def test_two_link_chain_equals_the_closed_form():
    a, b = models.two_link(m1=1.3, m2=0.7, a1=0.9, a2=1.1, fv=0.2), ja.TwoLinkArm(m1=1.3, m2=0.7, a1=0.9, a2=1.1,
                                                                                    fv=0.2)
    for q, qd, qdd in states(2, 8):
        np.testing.assert_allclose(a.mass_matrix(q), b.mass_matrix(q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.coriolis(q, qd), b.coriolis(q, qd), rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.gravity(q), b.gravity(q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.forward_dynamics(q, qd, qdd), b.forward_dynamics(q, qd, qdd), rtol=0, atol=1e-11)
        np.testing.assert_allclose(a.potential_energy(q), b.potential_energy(q), rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", sorted(ARMS))
def test_mass_matrix_symmetric_positive_definite_and_round_trip(name):
    arm = ARMS[name]()
    n = arm.n_joints
    for q, qd, qdd in states(n, 6, seed=1):
        M = np.asarray(arm.mass_matrix(q))
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M)[0] > 0
        u = arm.inverse_dynamics(q, qd, qdd)
        np.testing.assert_allclose(arm.forward_dynamics(q, qd, u), qdd, rtol=1e-9, atol=1e-9)


def _mixed_chain(seed=3):
    """Five joints, two of them prismatic, tilted axes, offset centres of mass, one nearly flat inertia."""
    rng = np.random.default_rng(seed)
    n = 5
    rot = np.stack([chain.rpy_matrix(rng.uniform(-np.pi, np.pi, 3)) for _ in range(n)])
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    r = rng.normal(size=(n, 4, 3)) * 0.2  # each link's inertia from four point masses: a physical body
    inertia = np.einsum("npk,npk->n", r, r)[:, None, None] * np.eye(3) - np.einsum("npi,npj->nij", r, r)
    inertia[2] = np.diag([1e-6, 0.2, 0.2])  # a rod: two principal inertias 2e5 times the third
    return chain.SerialArm(origin_rot=rot, origin_pos=rng.uniform(-0.4, 0.4, (n, 3)), axis=axis,
                           mass=rng.uniform(0.5, 3.0, n), com=rng.uniform(-0.2, 0.2, (n, 3)), inertia=inertia,
                           armature=0.01, joints=("revolute", "prismatic", "revolute", "prismatic", "revolute"))


@pytest.mark.parametrize("name", sorted(ARMS) + ["mixed"])
def test_composite_rigid_body_mass_matrix_equals_newton_euler_columns(name):
    """M by the composite-rigid-body algorithm equals M column by column from the recursion
    (two algorithms of one model), and the unrolled Cholesky solve inverts it."""
    arm = _mixed_chain() if name == "mixed" else ARMS[name]()
    for q, _, b in states(arm.n_joints, 6, seed=7):
        M, ref = arm.mass_matrix(q), arm.mass_matrix_rnea(q)
        np.testing.assert_allclose(M, ref, rtol=0, atol=1e-13 * float(jnp.max(jnp.abs(ref))))
        x = chain.cholesky_solve(M, jnp.asarray(b))
        np.testing.assert_allclose(x, np.linalg.solve(np.asarray(ref), b), rtol=1e-9,
                                   atol=1e-12 * np.linalg.cond(np.asarray(ref)) * np.max(np.abs(b)))


@pytest.mark.parametrize("name", sorted(ARMS) + ["mixed"])
def test_newton_euler_leaves_out_a_zero_velocity_or_acceleration_and_gives_the_same_forces(name):
    """rnea with None for q' or q'' equals it with zeros (the terms left out are exactly zero), and the
    program is smaller: gravity alone, what a PD-gravity law evaluates every sample, far smaller."""
    arm = _mixed_chain() if name == "mixed" else ARMS[name]()
    n = arm.n_joints
    zero = jnp.zeros(n)
    for q, qd, qdd in states(n, 4, seed=11):
        q, qd, qdd = (jnp.asarray(x) for x in (q, qd, qdd))
        np.testing.assert_array_equal(arm.rnea(q, qd, None), arm.rnea(q, qd, zero))
        np.testing.assert_array_equal(arm.rnea(q, None, qdd), arm.rnea(q, zero, qdd))
        np.testing.assert_array_equal(arm.gravity(q), arm.rnea(q, zero, zero))
        np.testing.assert_array_equal(arm.coriolis(q, qd), arm.rnea(q, qd, zero, gravity=False))
        assert arm.rnea(q, None, None, gravity=False).dtype == q.dtype
        np.testing.assert_array_equal(arm.rnea(q, None, None, gravity=False), zero)
    size = lambda f: len(jax.make_jaxpr(f)(zero).jaxpr.eqns)  # noqa: E731
    full = size(lambda q: arm.rnea(q, zero, zero))
    assert size(arm.gravity) < 0.5 * full
    assert size(lambda q: arm.nonlinear(q, zero + 0.1)) < full


@pytest.mark.parametrize("name", sorted(ARMS))
def test_coriolis_from_christoffel_symbols_and_skew_symmetry(name):
    """V from the Newton-Euler pass equals C(q, q') q' with C from the derivatives of M
    (Christoffel symbols), and M' - 2C is skew-symmetric (Table 2.3-1)."""
    arm = ARMS[name](fv=0.0) if name == "panda" else ARMS[name](friction=False)
    dM = jax.jacfwd(arm.mass_matrix)  # dM[k, j, i] = d M_kj / d q_i
    for q, qd, _ in states(arm.n_joints, 4, seed=2):
        D = np.asarray(dM(jnp.asarray(q)))
        C = 0.5 * (np.einsum("kji,i->kj", D, qd) + np.einsum("kij,i->kj", D, qd) - np.einsum("ijk,i->kj", D, qd))
        np.testing.assert_allclose(C @ qd, arm.coriolis(q, qd), rtol=1e-9, atol=1e-10)
        Mdot = np.einsum("kji,i->kj", D, qd)
        S = Mdot - 2 * C
        np.testing.assert_allclose(S, -S.T, rtol=0, atol=1e-10)


@pytest.mark.parametrize("name", sorted(ARMS))
def test_gravity_is_the_gradient_of_the_potential_energy(name):
    arm = ARMS[name]()
    for q, _, _ in states(arm.n_joints, 4, seed=3):
        np.testing.assert_allclose(arm.gravity(q), jax.grad(arm.potential_energy)(jnp.asarray(q)), rtol=1e-10,
                                   atol=1e-10)


def test_kinetic_energy_from_link_velocities_by_finite_differences():
    """1/2 q'^T M q' equals the sum over links of 1/2 m |v_c|^2 + 1/2 w^T I w, the velocities taken
    by central differences of the forward kinematics: independent of the Newton-Euler recursion."""
    arm = models.panda()
    q, qd, _ = states(7, 1, seed=4)[0]
    h = 1e-6

    def centres(q):
        R, p = arm.forward_kinematics(jnp.asarray(q))
        return np.asarray(R), np.asarray(p) + np.einsum("nij,nj->ni", np.asarray(R), np.asarray(arm.com))

    (Rp, cp), (Rm, cm), (R0, _) = centres(q + h * qd), centres(q - h * qd), centres(q)
    v = (cp - cm) / (2 * h)
    Rdot = (Rp - Rm) / (2 * h)
    T = 0.0
    for i in range(7):
        W = R0[i].T @ Rdot[i]  # body-frame angular velocity, skew form
        w = np.array([W[2, 1], W[0, 2], W[1, 0]])
        T += 0.5 * float(arm.mass[i]) * v[i] @ v[i] + 0.5 * w @ np.asarray(arm.inertia[i]) @ w
    np.testing.assert_allclose(float(arm.kinetic_energy(q, qd)), T, rtol=1e-7)


def test_energy_is_conserved_without_torque_or_friction():
    arm = models.puma560(motors=True, friction=False, quiet=True)
    dt, steps = 2e-4, 2500

    def f(x):
        q, qd = x[:6], x[6:]
        return jnp.concatenate([qd, arm.forward_dynamics(q, qd, jnp.zeros(6))])

    def step(x, _):
        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), None

    x0 = jnp.asarray([0.3, -0.5, 0.8, 0.2, -0.4, 0.1, 1.0, -0.5, 0.7, 2.0, -1.0, 3.0])
    energy = lambda x: arm.kinetic_energy(x[:6], x[6:]) + arm.potential_energy(x[:6])  # noqa: E731
    x1, _ = jax.lax.scan(step, x0, None, length=steps)
    e0, e1 = float(energy(x0)), float(energy(x1))
    assert abs(e1 - e0) < 1e-8 * max(abs(e0), 1.0)
    assert float(jnp.max(jnp.abs(x1 - x0))) > 0.1  # it did move


# Pinocchio runs in a child process: loaded beside jaxlib in one process, its native libraries
# make some later XLA CPU computations wait forever (seen with the margins of a 6-joint loop).
PINOCCHIO = """
import json, sys
import numpy as np
import pinocchio as pin
job = json.load(open(sys.argv[1]))
model = pin.buildModelFromXML(job["urdf"])
model.gravity.linear = np.asarray(job["gravity"])
model.armature = np.asarray(job["armature"])
data = model.createData()
out = []
for q, qd, qdd in job["states"]:
    q, qd, qdd = (np.asarray(x) for x in (q, qd, qdd))
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    g = pin.computeGeneralizedGravity(model, data, q).copy()
    tau = pin.rnea(model, data, q, qd, qdd).copy()  # with the armature, without friction
    out.append({"M": M.tolist(), "g": g.tolist(), "tau": tau.tolist()})
print(json.dumps(out))
"""


@pytest.mark.parametrize("name", sorted(ARMS))
def test_against_pinocchio_from_the_urdf_of_the_same_arm(name, tmp_path):
    import json
    import subprocess
    import sys

    if subprocess.run([sys.executable, "-c", "import pinocchio"], capture_output=True).returncode != 0:
        pytest.skip("pinocchio (the test extra 'pin') is not installed")
    arm = ARMS[name]()
    n = arm.n_joints
    cases = states(n, 5, seed=5)
    job = {"urdf": chain.to_urdf(arm), "gravity": np.asarray(arm.gravity_vector, float).tolist(),
           "armature": np.broadcast_to(np.asarray(arm.armature, float), (n,)).tolist(),
           "states": [[x.tolist() for x in c] for c in cases]}
    (tmp_path / "job.json").write_text(json.dumps(job))
    run = subprocess.run([sys.executable, "-c", PINOCCHIO, str(tmp_path / "job.json")], capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    fv = np.broadcast_to(np.asarray(arm.fv, float), (n,))
    for (q, qd, qdd), ref in zip(cases, json.loads(run.stdout)):
        np.testing.assert_allclose(arm.mass_matrix(q), ref["M"], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(arm.gravity(q), ref["g"], rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(arm.inverse_dynamics(q, qd, qdd) - fv * qd, ref["tau"], rtol=1e-10, atol=1e-10)


def test_urdf_and_dh_of_the_same_arm_agree_and_round_trip():
    arm = models.panda()
    back = chain.from_urdf(chain.to_urdf(arm))
    for q, qd, qdd in states(7, 3, seed=6):
        np.testing.assert_allclose(back.inverse_dynamics(q, qd, qdd), arm.inverse_dynamics(q, qd, qdd), atol=1e-10)
    R1, p1 = arm.end_effector(np.full(7, 0.3))
    R2, p2 = back.end_effector(np.full(7, 0.3))
    np.testing.assert_allclose(p1, p2, atol=1e-12)
    np.testing.assert_allclose(R1, R2, atol=1e-12)


PLANAR_URDF = os.path.join(os.path.dirname(__file__), "data", "planar_two_link.urdf")
with open(PLANAR_URDF) as _f:
    TWO_LINK_URDF = _f.read()


def test_a_hand_written_urdf_with_fixed_joints_and_rpy_gives_the_books_arm():
    """Base frame turned by rpy so the arm moves in the x-z plane; gravity along -z: the book's arm."""
    arm = chain.from_urdf(TWO_LINK_URDF, gravity_vector=(0.0, 0.0, -9.8))
    book = ja.TwoLinkArm()
    for q, qd, qdd in states(2, 4, seed=7):  # roll +pi/2 takes the arm's plane (x, y) to the world's (x, z)
        np.testing.assert_allclose(arm.mass_matrix(q), book.mass_matrix(q), atol=1e-12)
        np.testing.assert_allclose(arm.inverse_dynamics(q, qd, qdd), book.inverse_dynamics(q, qd, qdd), atol=1e-12)


def test_payload_is_vmappable_and_matches_a_heavier_last_link():
    arm = models.two_link()
    heavy = models.two_link(m2=1.5)
    q = jnp.asarray([0.3, -0.7])
    np.testing.assert_allclose(chain.add_payload(arm, 0.5).mass_matrix(q), heavy.mass_matrix(q), atol=1e-12)
    Ms = jax.vmap(lambda m: chain.add_payload(arm, m).mass_matrix(q))(jnp.linspace(0.0, 1.0, 5))
    assert Ms.shape == (5, 2, 2) and np.all(np.diff(np.asarray(Ms[:, 1, 1])) > 0)


def test_puma_warns_about_its_published_table_and_a_rollout_runs():
    with pytest.warns(UserWarning, match="link 1 has no mass.*triangle inequality"):
        arm = models.puma560()
    sim = ja.Simulation(controller=ja.pd_computed_torque, plant=arm,
                        trajectory=ja.Sinusoid(amplitude=np.full(6, 0.1), period=2.0, phase=np.zeros(6),
                                               offset=np.zeros(6)),
                        duration=0.2, dt=1e-3, u_max=np.full(6, 1e3))
    s = ja.evaluate(sim, ja.Gains(kp=400.0, kv=40.0))
    assert not bool(s.diverged) and float(np.max(np.asarray(s.max_abs_error))) < 0.1


@pytest.mark.parametrize(
    "text, message",
    [
        ("<robot><link name='a'/>", "not well-formed"),
        ("<robo/>", "root element"),
        ("<robot><link name='a'/><link name='b'/><joint name='j' type='floating'><parent link='a'/>"
         "<child link='b'/></joint></robot>", "joint 'j' is floating"),
        ("<robot><link name='a'/><link name='b'/><link name='c'/>"
         "<joint name='j1' type='revolute'><parent link='a'/><child link='b'/></joint>"
         "<joint name='j2' type='revolute'><parent link='a'/><child link='c'/></joint></robot>", "several moving child"),
        ("<robot><link name='a'/><link name='b'/><link name='c'/>"
         "<joint name='j1' type='revolute'><parent link='a'/><child link='b'/></joint>"
         "<joint name='j2' type='revolute'><parent link='c'/><child link='b'/></joint></robot>", "closed chains"),
        ("<robot><link name='a'/><link name='b'><inertial><mass value='-1'/></inertial></link>"
         "<joint name='j' type='revolute'><parent link='a'/><child link='b'/></joint></robot>", "mass must be"),
        ("<robot><link name='a'/><link name='b'><inertial><mass value='1'/>"
         "<inertia ixx='1' ixy='5' ixz='0' iyy='1' iyz='0' izz='1'/></inertial></link>"
         "<joint name='j' type='revolute'><parent link='a'/><child link='b'/></joint></robot>", "semidefinite"),
        ("<robot><link name='a'/><link name='b'/><joint name='j' type='revolute'><parent link='a'/>"
         "<child link='b'/><mimic joint='x'/></joint></robot>", "mimics"),
        ("<robot><link name='a'/><link name='b'/><joint name='j' type='revolute'><parent link='a'/>"
         "<child link='b'/></joint></robot>", "singular"),
    ],
)
def test_bad_urdf_is_refused_with_the_element_named(text, message):
    with pytest.raises(ValueError, match=message):
        chain.from_urdf(text)


def test_bad_dh_and_link_data_are_refused():
    z = np.zeros((2, 3))
    with pytest.raises(ValueError, match="dh must be"):
        chain.from_dh([(1.0, 0.0, 0.0)], mass=[1.0], com=[[0, 0, 0]], inertia=np.zeros((1, 3, 3)))
    with pytest.raises(ValueError, match=r"mass\[1\]"):
        chain.from_dh([(1, 0, 0, 0), (1, 0, 0, 0)], mass=[1.0, -1.0], com=z, inertia=np.zeros((2, 3, 3)))
    bad = np.zeros((2, 3, 3))
    bad[0] = [[1, 0, 0], [0, 1, 0], [0.5, 0, 1]]
    with pytest.raises(ValueError, match=r"inertia\[0\] must be symmetric"):
        chain.from_dh([(1, 0, 0, 0), (1, 0, 0, 0)], mass=[1.0, 1.0], com=z, inertia=bad)
    with pytest.raises(ValueError, match="singular"):
        chain.from_dh([(1, 0, 0, 0), (1, 0, 0, 0)], mass=[0.0, 0.0], com=z, inertia=np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match="joints must name"):
        chain.from_dh([(1, 0, 0, 0)], mass=[1.0], com=[[0, 0, 0]], inertia=np.zeros((1, 3, 3)), joints=["ball"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the book's arm is ordinary: no warning
        models.two_link()


def test_the_laws_and_the_analysis_take_a_general_arm():
    """The decoupled joint model, the sampled-loop margins, the inertia range and the torque feasibility
    of a PUMA loop."""
    from jaxarm import analysis

    arm = quiet_puma()
    joint = ja.decoupled_joint_model(arm)
    np.testing.assert_allclose(joint.J, np.diag(np.asarray(arm.mass_matrix(np.zeros(6)))), rtol=1e-12)
    np.testing.assert_allclose(joint.B, arm.viscous(), rtol=1e-12)
    sim = ja.Simulation(controller=ja.pd_gravity, plant=arm,
                        trajectory=ja.Sinusoid(amplitude=np.full(6, 0.2), period=2.0, phase=np.zeros(6),
                                               offset=np.zeros(6)),
                        duration=0.5, dt=1e-3, u_max=np.full(6, 200.0))
    m = analysis.loop_margins(sim, ja.Gains(kp=np.full(6, 400.0), kv=np.full(6, 40.0)), points=8)
    assert 1 < float(m["gain_margin"]) < np.inf and int(m["delay_margin"]) >= 1
    lo, hi = analysis.inertia_range(arm, analysis.configurations(sim, 16))
    assert np.all(np.asarray(lo) > 0) and np.all(np.asarray(hi) >= np.asarray(lo))
    f = analysis.feasibility(sim)
    assert f["feasible"] and len(f["required"]) == 6


def test_to_urdf_writes_the_limits_it_is_given_and_declares_none_it_does_not_know(tmp_path):
    """An identified arm's URDF carries the nominal's limits: each finite one written, an unknown one left out (read
    back as infinite), never a placeholder such as effort 1e6 that a tuner would take for the drive's limit."""
    from jaxarm.plants import urdf_joint_limits

    planar = os.path.join(os.path.dirname(__file__), "data", "planar_two_link.urdf")
    arm = chain.from_urdf(planar)
    lim = urdf_joint_limits(planar)
    assert np.isinf(lim["effort"][0]) and lim["effort"][1] == 50.0  # the file declares the elbow's only
    lim["velocity"][0] = 4.0  # and a joint with a speed limit but no effort limit
    path = tmp_path / "arm.urdf"
    path.write_text(chain.to_urdf(arm, limits=lim))
    back = urdf_joint_limits(str(path))
    for k in ("lower", "upper", "velocity", "effort"):
        np.testing.assert_array_equal(back[k], lim[k])
    text = path.read_text()
    assert "1e6" not in text and '<limit velocity="4.0"/>' in text and 'effort="50.0"' in text, text
    np.testing.assert_allclose(chain.from_urdf(str(path)).mass_matrix(jnp.array([0.3, -0.2])),
                               arm.mass_matrix(jnp.array([0.3, -0.2])), rtol=1e-15)
