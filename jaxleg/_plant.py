"""The JAX plant: the true leg's forward dynamics integrated in time."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from jaxleg import _newton_euler
from jaxleg._params import LegParams

INTEGRATORS = ("rk4", "euler")
Accel = Callable[[jax.Array, jax.Array], jax.Array]


def integrate_step(accel: Accel, q: jax.Array, qd: jax.Array, dt, method: str = "rk4"):
    """One step of qdd = accel(q, qd) over dt s.

    ``method`` is "rk4" (classic fourth order) or "euler" (semi-implicit:
    qd += dt qdd, then q += dt qd). Returns (q, qd, qdd at the step's start).
    """
    if method == "euler":
        qdd = accel(q, qd)
        qd_new = qd + dt * qdd
        return q + dt * qd_new, qd_new, qdd
    if method != "rk4":
        raise ValueError(f"method = {method!r}; expected one of {INTEGRATORS}")
    # The four stages run as a loop over the tableau, so the program holds one copy of the
    # dynamics instead of four: a quarter of the compile time, at the same arithmetic.
    offsets = jnp.array([0.0, 0.5, 0.5, 1.0], qd.dtype) * dt
    weights = jnp.array([1.0, 2.0, 2.0, 1.0], qd.dtype) * (dt / 6.0)

    def stage(carry, coef):
        k_q, k_qd, sum_q, sum_qd = carry
        offset, weight = coef
        q_i, qd_i = q + offset * k_q, qd + offset * k_qd
        qdd_i = accel(q_i, qd_i)
        return (qd_i, qdd_i, sum_q + weight * qd_i, sum_qd + weight * qdd_i), qdd_i

    zero = jnp.zeros_like(qd)
    (_, _, dq, dqd), stages = jax.lax.scan(stage, (zero, zero, zero, zero), (offsets, weights))
    return q + dq, qd + dqd, stages[0]


def plant_step(p: LegParams, q: jax.Array, qd: jax.Array, tau: jax.Array, dt, method: str = "rk4"):
    """Advance the leg p by dt s under constant torque tau (4,) N m.

    Uses the fast Newton-Euler forward dynamics (``forward_dynamics_ne``).

    Returns (q, qd, qdd at the step's start).
    """
    return integrate_step(lambda q, qd: _newton_euler.forward_dynamics_ne(p, q, qd, tau), q, qd, dt, method)
