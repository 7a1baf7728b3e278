"""Bundled arms with their published parameters (SI units), as :class:`~jaxarm.plants.SerialArm`.

- :func:`two_link`: the book's two-link planar elbow arm (Example 3.2-2: point masses at
  the link ends, q1 from the horizontal), the general algorithm's counterpart of
  :class:`~jaxarm.TwoLinkArm`'s closed form.
- :func:`puma560`: the Unimation PUMA 560, the consensus parameters of P. Corke and
  B. Armstrong-Helouvry, "A search for consensus among model parameters reported for
  the PUMA 560 robot", Proc. IEEE ICRA 1994, pp. 1608-1613 (standard DH; link masses,
  centres of mass and inertias from Armstrong, Khatib & Burdick 1986 with the
  corrections listed there), with its motor inertias, gear ratios and friction.
- :func:`panda`: the Franka Emika Panda (7 joints), the physically feasible parameters
  identified by C. Gaz, M. Cognetti, A. Oliva, P. Robuffo Giordano and A. De Luca,
  "Dynamic identification of the Franka Emika Panda robot with retrieval of feasible
  parameters using penalty-based optimization", IEEE RA-L 4(4), 2019 (modified DH of the
  manufacturer; Tables VIII-IX of the supplementary material).  Their friction model
  (a sigmoid per joint) is not the book's and is left out: ``fv`` is zero unless given.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from jaxarm.plants import STANDARD_GRAVITY, SerialArm, from_dh

BUNDLED = ("two_link", "puma560", "panda")


def two_link(m1=1.0, m2=1.0, a1=1.0, a2=1.0, g=9.8, fv=0.0) -> SerialArm:
    """The book's arm (defaults: m = 1 kg, a = 1 m, g = 9.8): planar, gravity along -y of the base."""
    z = np.zeros((2, 3))
    return from_dh([(a1, 0.0, 0.0, 0.0), (a2, 0.0, 0.0, 0.0)], mass=[m1, m2], com=z, inertia=np.zeros((2, 3, 3)),
                   gravity_vector=(0.0, -g, 0.0), fv=fv, name="two-link arm (Example 3.2-2)")


# PUMA 560 (Corke & Armstrong-Helouvry 1994), standard DH rows (a, alpha, d, theta)
_PUMA_DH = [(0.0, math.pi / 2, 0.0, 0.0), (0.4318, 0.0, 0.0, 0.0), (0.0203, -math.pi / 2, 0.15005, 0.0),
            (0.0, math.pi / 2, 0.4318, 0.0), (0.0, -math.pi / 2, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)]
_PUMA_MASS = [0.0, 17.4, 4.8, 0.82, 0.34, 0.09]
_PUMA_COM = [(0, 0, 0), (-0.3638, 0.006, 0.2275), (-0.0203, -0.0141, 0.070), (0, 0.019, 0), (0, 0, 0), (0, 0, 0.032)]
_PUMA_INERTIA = [(0, 0.35, 0, 0, 0, 0), (0.13, 0.524, 0.539, 0, 0, 0), (0.066, 0.086, 0.0125, 0, 0, 0),
                 (1.8e-3, 1.3e-3, 1.8e-3, 0, 0, 0), (0.3e-3, 0.4e-3, 0.3e-3, 0, 0, 0),
                 (0.15e-3, 0.15e-3, 0.04e-3, 0, 0, 0)]  # Ixx, Iyy, Izz, Ixy, Iyz, Ixz about the centre of mass
_PUMA_JM = [200e-6, 200e-6, 200e-6, 33e-6, 33e-6, 33e-6]  # rotor inertia, kg m^2
_PUMA_GEAR = [-62.6111, 107.815, -53.7063, 76.0364, 71.923, 76.686]  # motor turns per joint turn
_PUMA_B = [1.48e-3, 0.817e-3, 1.38e-3, 71.2e-6, 82.6e-6, 36.7e-6]  # motor viscous friction, N m s/rad
_PUMA_TC = [(0.395, -0.435), (0.126, -0.071), (0.132, -0.105), (11.2e-3, -16.9e-3), (9.26e-3, -14.5e-3),
            (3.96e-3, -10.5e-3)]  # motor Coulomb friction (+, -), N m


def puma560(motors: bool = True, friction: bool = True, coulomb: bool = False, quiet: bool = False) -> SerialArm:
    """The PUMA 560.

    ``motors``: add each motor's rotor inertia through its gear, r^2 J_m, to diag M
    (3.4-52; 0.78 kg m^2 on joint 1, more than the links give it at some poses).
    ``friction``: the motors' viscous friction at the joints, r^2 B (N m s/rad);
    ``coulomb`` adds the mean of the two directions' Coulomb friction, |r| T_c (the
    smoothed model of :class:`~jaxarm.TwoLinkArm`).  The published table has a massless
    link 1 whose inertia is only semidefinite and a link-3 inertia that breaks the
    triangle inequality; the mass matrix is positive definite all the same, and a
    warning says so (``quiet=True``: none).
    """
    G = np.asarray(_PUMA_GEAR)
    kw = {}
    if motors:
        kw["armature"] = G**2 * np.asarray(_PUMA_JM)
    if friction:
        kw["fv"] = G**2 * np.asarray(_PUMA_B)
    if coulomb:
        kw["fc"] = np.abs(G) * np.mean(np.abs(np.asarray(_PUMA_TC)), axis=1)
    with warnings.catch_warnings():
        if quiet:
            warnings.simplefilter("ignore")
        return from_dh(_PUMA_DH, mass=_PUMA_MASS, com=_PUMA_COM, inertia=_PUMA_INERTIA,
                       gravity_vector=(0.0, 0.0, -STANDARD_GRAVITY), name="PUMA 560", **kw)


# Franka Emika Panda (Gaz et al. 2019): modified DH rows (a_{i-1}, alpha_{i-1}, d_i, theta_i)
_PANDA_DH = [(0.0, 0.0, 0.333, 0.0), (0.0, -math.pi / 2, 0.0, 0.0), (0.0, math.pi / 2, 0.316, 0.0),
             (0.0825, math.pi / 2, 0.0, 0.0), (-0.0825, -math.pi / 2, 0.384, 0.0), (0.0, math.pi / 2, 0.0, 0.0),
             (0.088, math.pi / 2, 0.0, 0.0)]
_PANDA_FLANGE = 0.107  # m along z of frame 7
_PANDA_MASS = [4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 7.35522e-01]
_PANDA_COM = [(3.875e-03, 2.081e-03, 0.0), (-3.141e-03, -2.872e-02, 3.495e-03),
              (2.7518e-02, 3.9252e-02, -6.6502e-02), (-5.317e-02, 1.04419e-01, 2.7454e-02),
              (-1.1953e-02, 4.1065e-02, -3.8437e-02), (6.0149e-02, -1.4117e-02, -1.0517e-02),
              (1.0517e-02, -4.252e-03, 6.1597e-02)]
# about the centre of mass, link frame: Ixx, Ixy, Ixz, Iyy, Iyz, Izz
_PANDA_INERTIA = [(7.0337e-01, -1.3900e-04, 6.7720e-03, 7.0661e-01, 1.9169e-02, 9.1170e-03),
                  (7.9620e-03, -3.9250e-03, 1.0254e-02, 2.8110e-02, 7.0400e-04, 2.5995e-02),
                  (3.7242e-02, -4.7610e-03, -1.1396e-02, 3.6155e-02, -1.2805e-02, 1.0830e-02),
                  (2.5853e-02, 7.7960e-03, -1.3320e-03, 1.9552e-02, 8.6410e-03, 2.8323e-02),
                  (3.5549e-02, -2.1170e-03, -4.0370e-03, 2.9474e-02, 2.2900e-04, 8.6270e-03),
                  (1.9640e-03, 1.0900e-04, -1.1580e-03, 4.3540e-03, 3.4100e-04, 5.4330e-03),
                  (1.2516e-02, -4.2800e-04, -1.1960e-03, 1.0027e-02, -7.4100e-04, 4.8150e-03)]


def panda(fv=0.0) -> SerialArm:
    """The Franka Emika Panda; the tool frame is the flange."""
    I = np.asarray(_PANDA_INERTIA)
    xx, xy, xz, yy, yz, zz = I.T
    tensor = np.stack([np.stack([xx, xy, xz], -1), np.stack([xy, yy, yz], -1), np.stack([xz, yz, zz], -1)], 1)
    return from_dh(_PANDA_DH, convention="modified", mass=_PANDA_MASS, com=_PANDA_COM, inertia=tensor,
                   gravity_vector=(0.0, 0.0, -STANDARD_GRAVITY), fv=fv,
                   tool=(np.eye(3), np.array([0.0, 0.0, _PANDA_FLANGE])), name="Franka Emika Panda")


def bundled(name: str, **kw) -> SerialArm:
    """A bundled arm by name (one of :data:`BUNDLED`)."""
    makers = {"two_link": two_link, "puma560": puma560, "panda": panda}
    if name not in makers:
        raise ValueError(f"arm must be one of {BUNDLED} (got {name!r})")
    return makers[name](**kw)
