"""The book's setup: Example 3.4-4's initial state and simulation (Lewis, Dawson & Abdallah, Sec. 3.4)."""

from __future__ import annotations

from jaxarm.controllers import classical_pid
from jaxarm.simulation import Simulation

BOOK_X0 = (0.1, 0.0, 0.0, 0.0)
"""Initial state of the book's Examples 3.4-1 ... 3.4-4 (inferred from reproductions)."""


def book_simulation(controller=classical_pid, u_max=float("inf"), **overrides) -> Simulation:
    """Example 3.4-4's setup: book arm and sinusoid, x0 = BOOK_X0, dt = 1 ms, 10 s."""
    kw = dict(controller=controller, x0=BOOK_X0, dt=1e-3, duration=10.0, u_max=u_max)
    kw.update(overrides)
    return Simulation(**kw)
