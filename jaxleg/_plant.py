"""The JAX plant: the true leg's forward dynamics integrated in time."""

from __future__ import annotations

from typing import Callable

import jax

from jaxleg import _newton_euler
from jaxleg._params import LegParams

INTEGRATORS = ("rk4", "euler")
Accel = Callable[[jax.Array, jax.Array], jax.Array]


def integrate_step(accel: Accel, q: jax.Array, qd: jax.Array, dt, method: str = "rk4"):
    """One step of qdd = accel(q, qd) over dt s.

    ``method`` is "rk4" (classic fourth order) or "euler" (semi-implicit:
    qd += dt qdd, then q += dt qd). Returns (q, qd, qdd at the step's start).
    """
    qdd = accel(q, qd)
    if method == "euler":
        qd_new = qd + dt * qdd
        return q + dt * qd_new, qd_new, qdd
    if method != "rk4":
        raise ValueError(f"method = {method!r}; expected one of {INTEGRATORS}")
    k2v = qd + 0.5 * dt * qdd
    k2a = accel(q + 0.5 * dt * qd, k2v)
    k3v = qd + 0.5 * dt * k2a
    k3a = accel(q + 0.5 * dt * k2v, k3v)
    k4v = qd + dt * k3a
    k4a = accel(q + dt * k3v, k4v)
    q_new = q + dt / 6.0 * (qd + 2.0 * k2v + 2.0 * k3v + k4v)
    qd_new = qd + dt / 6.0 * (qdd + 2.0 * k2a + 2.0 * k3a + k4a)
    return q_new, qd_new, qdd


def plant_step(p: LegParams, q: jax.Array, qd: jax.Array, tau: jax.Array, dt, method: str = "rk4"):
    """Advance the leg p by dt s under constant torque tau (4,) N m.

    Uses the fast Newton-Euler forward dynamics (``forward_dynamics_ne``).

    Returns (q, qd, qdd at the step's start).
    """
    return integrate_step(lambda q, qd: _newton_euler.forward_dynamics_ne(p, q, qd, tau), q, qd, dt, method)
