"""Every margin the tuner reports is of the sampled loop the rollout runs, and each says which loop it is.

Each joint's gain, phase and delay margins (its loop with the others closed, jaxarm.analysis.classical)
against python-control's stability_margins on that loop built by closing the other joints in state space,
at every configuration of the motion, on the two-link, the PUMA 560 and the Panda; against the disk margins
they must respect; and the all-at-once gain margin against the closed loop's eigenvalues."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import jaxarm as ja
from jaxarm.analysis import disk_range
from jaxarm.analysis import simulation as asim
from jaxarm.analysis.classical import joint_margins
from jaxarm.linalg import host_radius
from tuning.config import TuneConfig
from tuning.problem import build_problem
from tuning.params import to_params
from tuning.report import FRAGILE_DISK_MARGIN, MARGIN_LOOPS, fragility, margins_report, response_report

POINTS = 4

ARMS = {  # the configured initial gains, and on the book's arm gains with a low phase margin on joint 2
    "two_link": dict(),
    "two_link, light damping": dict(kp=[400.0, 900.0], kv=[12.0, 3.0], ki=[400.0, 200.0], per_joint=True),
    "puma560": dict(arm="puma560", u_max=[50.0, 100.0, 50.0, 10.0, 10.0, 10.0]),
    "panda": dict(arm="panda"),
}


def _loop(case):
    cfg = TuneConfig(**ARMS[case], float64=True)
    problem = build_problem(cfg)
    sim, gains = problem.final, to_params(problem.theta0, problem.space)
    return sim, gains


def _python_control(A, B, C, T, i):
    """python-control's margins of joint i's loop, the others closed in state space: its own frequency
    response on a grid of 6000 up to Nyquist, its own crossing search."""
    control = pytest.importorskip("control")
    n = B.shape[-1]
    others = [j for j in range(n) if j != i]
    Ai = A + B[:, others] @ C[others]
    nyquist = np.pi / T
    sys = control.ss(Ai, B[:, [i]], -C[[i]], 0, T)
    frd = control.frd(sys, np.logspace(np.log10(nyquist) - 6, np.log10(nyquist * (1 - 1e-6)), 6000))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, _, _, wc, _ = (np.atleast_1d(x) for x in control.stability_margins(frd, returnall=True))
    up = np.min(gm[gm > 1], initial=np.inf)
    lo = np.max(gm[gm < 1], initial=0.0)
    p = pm[np.argmin(np.abs(pm))] if pm.size else np.inf
    dm = 0.0 if np.any(pm < 0) else np.min(np.radians(pm) / (wc * T), initial=np.inf)
    return up, lo, p, dm


@pytest.mark.parametrize("case", list(ARMS))
def test_each_joints_margins_equal_python_controls_at_every_configuration(case):
    ja.enable_float64()
    sim, gains = _loop(case)
    lin = asim._linearised(sim, POINTS, 0.0)
    kp, kv, ki = asim._lin_gains(sim, lin, gains)
    A, B, C = asim._broken(lin, sim.sensor, kp, kv, ki)
    T = float(lin.T)
    n = B.shape[-1]
    theirs = np.array([[_python_control(A[p], B[p], C[p], T, i) for i in range(n)] for p in range(A.shape[0])])
    ours = np.array([[[m[k][i] for k in ("gain_margin", "lower_gain_margin", "phase_margin_deg", "delay_margin")]
                      for i in range(n)] for m in (joint_margins(a, b, c, T) for a, b, c in zip(A, B, C))])
    np.testing.assert_allclose(ours, theirs, rtol=1e-7, atol=1e-9)
    # the worst over the motion is what the report gives
    m = asim.loop_margins(sim, gains, points=POINTS)
    np.testing.assert_allclose(m["loop_phase_margin_deg"], np.min(theirs[:, :, 2], 0), rtol=1e-7)
    np.testing.assert_allclose(m["loop_gain_margin"], np.min(theirs[:, :, 0], 0), rtol=1e-7)
    np.testing.assert_allclose(m["loop_lower_gain_margin"], np.max(theirs[:, :, 1], 0), rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(m["loop_delay_margin"], np.min(theirs[:, :, 3], 0), rtol=1e-7)
    np.testing.assert_allclose(m["loop_delay_margin_s"], T * m["loop_delay_margin"], rtol=1e-12)
    # a loop's disk margin alpha guarantees its phase and gain margins (Seiler et al. 2020): the margins
    # cannot contradict each other
    lo, hi, phase = disk_range(m["loop_disk_margin"])
    assert np.all(m["loop_phase_margin_deg"] >= phase - 1e-6)
    assert np.all(m["loop_gain_margin"] >= hi * (1 - 1e-6)) and np.all(m["loop_lower_gain_margin"] <= lo + 1e-9)
    # the all-at-once gain margin: every joint's gains times g, the closed loop's eigenvalues (numpy)
    g = m["gain_margin"]
    if np.isfinite(g):
        radius = lambda f: max(host_radius(a + f * b @ c) for a, b, c in zip(A, B, C))  # noqa: E731
        assert radius(g * (1 - 1e-4)) < 1 < radius(g * (1 + 1e-4))


def test_a_fragile_loop_is_reported_per_joint_and_warned_of_in_words():
    """The light-damping gains: small phase margins per joint, a coupled disk margin below 0.3 and large
    overshoot.  The report carries each figure with the loop it is of, and no figure of another model; the
    warning says what change destabilises which joint, in the report's own numbers."""
    ja.enable_float64()
    sim, gains = _loop("two_link, light damping")
    r = margins_report(sim, gains)
    assert r["loops"] == MARGIN_LOOPS
    named = set(MARGIN_LOOPS["all joints at once"]) | set(MARGIN_LOOPS["each joint, the others closed"])
    assert named | {"J_low", "J_high", "loops"} == set(r)
    assert all(len(r[k]) == 2 for k in MARGIN_LOOPS["each joint, the others closed"])
    assert max(r["loop_phase_margin_deg"]) < 30 and r["disk_margin"] < FRAGILE_DISK_MARGIN
    steps = response_report(sim, gains)
    warnings_ = fragility(r, steps)
    assert len(warnings_) == 2
    assert f"coupled disk margin {r['disk_margin']:.3f}" in warnings_[0]
    for i in range(2):
        assert (f"{r['loop_phase_margin_deg'][i]:.1f} deg more phase lag on joint {i + 1} alone (a delay of "
                f"{r['loop_delay_margin'][i]:.2f} samples) destabilises it") in warnings_[0]
    assert f"joint 1 overshoots a set-point step by {100 * steps['overshoot'][0]:.0f} %" in warnings_[1]
    # gains that are not fragile draw no warning
    sim, gains = _loop("two_link")
    assert fragility(margins_report(sim, gains), response_report(sim, gains)) == []
