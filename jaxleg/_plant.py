"""The JAX plant: the true leg's forward dynamics integrated in time."""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxleg import _newton_euler
from jaxleg._dims import LEG
from jaxleg._params import LegParams
from jaxleg._types import Joints

INTEGRATORS = ("rk4", "euler")
Accel = Callable[[jax.Array, jax.Array], jax.Array]


class PlantEffects(NamedTuple):
    """What the plant has and the controller's model does not; zeros (the default) turn each off.

    Coulomb friction is smoothed, ``friction * tanh(qd / friction_velocity)``, and
    held over each plant step (as MuJoCo holds ``qfrc_applied`` over its RK4 stages);
    damping and armature act at every stage. The sensor bias offsets the torque the
    estimator is fed, not the torque the motors apply.
    """

    damping: jax.Array  # (4,) N m s/rad, viscous joint damping
    friction: jax.Array  # (4,) N m, Coulomb friction torque
    friction_velocity: jax.Array  # () rad/s, the tanh smoothing speed
    armature: jax.Array  # (4,) kg m^2, rotor inertia added to M's diagonal
    sensor_bias: jax.Array  # (4,) N m, offset of the measured torque

    @classmethod
    def none(cls, dtype=None, joints: int = LEG.joints, **overrides) -> "PlantEffects":
        """All effects off (friction_velocity 0.01 rad/s); overrides are scalars or (joints,) values."""
        values = dict(damping=0.0, friction=0.0, armature=0.0, sensor_bias=0.0)
        values.update(overrides)
        per_joint = lambda v: jnp.broadcast_to(jnp.asarray(v, dtype), (joints,))
        vec = {k: per_joint(v) for k, v in values.items() if k != "friction_velocity"}
        return cls(friction_velocity=jnp.asarray(values.get("friction_velocity", 0.01), dtype), **vec)

    def friction_torque(self, qd: jax.Array) -> jax.Array:
        """The Coulomb friction torque (4,) N m opposing joint velocity qd."""
        return self.friction * jnp.tanh(qd / self.friction_velocity)


def integrate_step(accel: Accel, q: Joints, qd: Joints, dt, method: str = "rk4", unroll: bool = False):
    """One step of qdd = accel(q, qd) over dt s.

    ``method`` is "rk4" (classic fourth order) or "euler" (semi-implicit:
    qd += dt qdd, then q += dt qd). ``unroll`` writes RK4's four stages out
    instead of looping over them: the same numbers, fewer kernel launches on a
    GPU, a longer compile. Returns (q, qd, qdd at the step's start).
    """
    if method == "euler":
        qdd = accel(q, qd)
        qd_new = qd + dt * qdd
        return q + dt * qd_new, qd_new, qdd
    if method != "rk4":
        raise ValueError(f"method = {method!r}; expected one of {INTEGRATORS}")
    # By default the four stages run as a loop over the tableau, so the program holds one copy
    # of the dynamics instead of four: a quarter of the compile time, at the same arithmetic.
    offsets = jnp.array([0.0, 0.5, 0.5, 1.0], qd.dtype) * dt
    weights = jnp.array([1.0, 2.0, 2.0, 1.0], qd.dtype) * (dt / 6.0)

    def stage(carry, coef):
        k_q, k_qd, sum_q, sum_qd = carry
        offset, weight = coef
        q_i, qd_i = q + offset * k_q, qd + offset * k_qd
        qdd_i = accel(q_i, qd_i)
        return (qd_i, qdd_i, sum_q + weight * qd_i, sum_qd + weight * qdd_i), qdd_i

    zero = jnp.zeros_like(qd)
    (_, _, dq, dqd), stages = jax.lax.scan(stage, (zero, zero, zero, zero), (offsets, weights), unroll=unroll)
    return q + dq, qd + dqd, stages[0]


def plant_step(p: LegParams, q: Joints, qd: Joints, tau: Joints, dt, method: str = "rk4",
               effects: PlantEffects | None = None, unroll: bool = False):
    """Advance the leg p by dt s under constant motor torque tau (4,) N m.

    Uses the fast Newton-Euler forward dynamics (``forward_dynamics_ne``), with
    the plant-only ``effects`` (damping, friction, armature) where given;
    ``unroll`` as in ``integrate_step``.

    Returns (q, qd, qdd at the step's start).
    """
    if effects is None:
        return integrate_step(lambda q, qd: _newton_euler.forward_dynamics_ne(p, q, qd, tau), q, qd, dt, method,
                              unroll)
    tau = tau - effects.friction_torque(qd)
    return integrate_step(
        lambda q, qd: _newton_euler.forward_dynamics_ne(p, q, qd, tau - effects.damping * qd, effects.armature),
        q, qd, dt, method, unroll)


class Plant(NamedTuple):
    """A plant over one control period: ``step((q, qd), tau) -> ((q, qd), qdd)``.

    tau (4,) N m is held over the period; qdd (4,) rad/s^2 is the plant's true
    acceleration at the period's start. ``jax_plant`` and ``jaxleg._mjx_plant.mjx_plant``
    build one.
    """

    step: Callable


def jax_plant(p: LegParams, dt, substeps: int, method: str = "rk4", effects: PlantEffects | None = None,
              unroll: bool = False) -> Plant:
    """The leg p integrated here (``plant_step``): substeps steps of dt s per control period."""
    def step(state, tau):
        def substep(s, _):
            q, qd, qdd = plant_step(p, s[0], s[1], tau, dt, method, effects, unroll)
            return (q, qd), qdd
        state, qdds = jax.lax.scan(substep, state, None, length=substeps)
        return state, qdds[0]
    return Plant(step)
