"""What the estimator sees: the measured state, and the regression pair (Y, tau) of one control step.

Three ways to form the pair without the plant's true acceleration at hand or with it:

* "true": Y(q, qd, qdd) at the measured state with the plant's true acceleration
  at the step's start (the ideal sensor);
* "difference": Y at the hold's mid-point with qdd the difference of measured
  velocities over the period;
* "filtered": no acceleration at all. With the momentum regressor Y_p (p = Y_p theta)
  and the momentum-free one Y_n (tau = d/dt(Y_p theta) + Y_n theta), both sides
  low-passed by a / (s + a): tau_f = [a (Y_p - Y_p,f) + Y_n,f] theta.

Optional friction columns (``friction_velocity`` not None) append, per joint,
viscous qd_j, Coulomb tanh(qd_j / v) and a constant offset to Y.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg import _controllers, _linalg, _newton_euler, _regressors
from jaxleg._controllers import Model
from jaxleg._dims import LEG

ACCELERATIONS = ("true", "difference", "filtered")
# Per joint j, b_j qd_j + f_j tanh(qd_j / v) + o_j appended to the regressor, with the plant's own smoothing
# speed v (PlantEffects.friction_velocity); o_j absorbs a torque-sensor bias.
FRICTION_COLUMNS = LEG.friction_columns  # b_1..b_4 (N m s/rad), f_1..f_4 (N m), o_1..o_4 (N m)


class FilterState(NamedTuple):
    """The "filtered" mode's low-passed signals and the previous sample's regressors (n columns incl. friction)."""

    torque: jax.Array  # (4,) N m, tau_f
    momentum: jax.Array  # (4, n) Y_p,f
    free: jax.Array  # (4, n) Y_n,f
    momentum_prev: jax.Array  # (4, n) Y_p at the previous sample
    free_prev: jax.Array  # (4, n) Y_n at the previous sample


def known_zero(x) -> bool:
    """x is a concrete array of zeros (not a tracer): work it would scale can be skipped, exactly."""
    return not isinstance(x, jax.core.Tracer) and not np.any(np.asarray(x))


def standard_noise(key: jax.Array, k, dtype, joints: int = LEG.joints) -> tuple[jax.Array, jax.Array]:
    """The standard normal draws (joints,), (joints,) of the measurement after control step k - 1, keyed by key
    and k (so any split of a run into segments, and any driver of the loop, draws the same)."""
    kq, kqd = jax.random.split(jax.random.fold_in(key, k))
    return jax.random.normal(kq, (joints,), dtype), jax.random.normal(kqd, (joints,), dtype)


def noise_source(key: jax.Array, dtype, joints: int = LEG.joints):
    """``draw(k) = standard_noise(key, k, dtype, joints)``: one leg's draws, as ``measure`` reads them."""
    return lambda k: standard_noise(key, k, dtype, joints)


def measure(q_noise, qd_noise, draw, k, q, qd):
    """The state q, qd (4,) as measured after control step k - 1: Gaussian noise of std q_noise (rad) and
    qd_noise (rad/s), the standard draws from ``draw(k)`` (``standard_noise`` of the leg's key)."""
    if known_zero(q_noise) and known_zero(qd_noise):
        return q, qd
    zq, zqd = draw(k)
    return q + q_noise * zq, qd + qd_noise * zqd


def friction_columns(friction_velocity, qd, offset: bool = True) -> jax.Array:
    """(4, FRICTION_COLUMNS) [diag(qd), diag(tanh(qd / v)), I] (the offset's I zero where offset is False),
    or (4, 0) where friction_velocity (v, rad/s) is None."""
    if friction_velocity is None:
        return jnp.zeros((qd.shape[-1], 0), qd.dtype)
    eye = jnp.eye(qd.shape[-1], dtype=qd.dtype)
    return jnp.concatenate([_regressors.friction_regressor(qd, friction_velocity), eye if offset else 0.0 * eye],
                           axis=1)


def with_friction(friction_velocity, y, qd) -> jax.Array:
    """The regressor y (4, n) with the friction columns at velocity qd appended."""
    return jnp.concatenate([y, friction_columns(friction_velocity, qd)], axis=1)


def filter_regressors(model: Model, friction_velocity, q, qd) -> tuple[jax.Array, jax.Array]:
    """Momentum regressor Y_p and momentum-free regressor Y_n, each (4, n [+ FRICTION_COLUMNS]).

    Friction and offset need no acceleration: their columns join Y_n (and zeros Y_p).
    """
    p = model.p_nom
    zero = jnp.zeros(model.basis.shape[0], q.dtype)  # pi: 20 on the leg, 10 nbody on a robot
    yp = jax.jacfwd(lambda pi: _newton_euler.momentum_pi(p, pi, q, qd))(zero)
    yn = jax.jacfwd(lambda pi: _newton_euler.momentum_free_torque_pi(p, pi, q, qd))(zero)
    yp, yn = _linalg.matmul(yp, model.basis), _linalg.matmul(yn, model.basis)
    extra = friction_columns(friction_velocity, qd)
    return jnp.concatenate([yp, jnp.zeros_like(extra)], axis=1), jnp.concatenate([yn, extra], axis=1)


def initial_filter(mode: str, model: Model, friction_velocity, q, qd) -> FilterState | tuple:
    """The filter's state at the first measured state q, qd: zero torque, the regressors there; () unless "filtered"."""
    if mode != "filtered":
        return ()
    yp, yn = filter_regressors(model, friction_velocity, q, qd)
    return FilterState(jnp.zeros(q.shape[-1], q.dtype), yp, jnp.zeros_like(yn), yp, yn)


def _pair_true(model, friction_velocity, lowpass, dt, filt, before, after, qdd_true, tau):
    (q0, qd0), _ = before, after
    return with_friction(friction_velocity, _controllers.regressor(model, q0, qd0, qdd_true), qd0), tau, filt


def _pair_difference(model, friction_velocity, lowpass, dt, filt, before, after, qdd_true, tau):
    (q0, qd0), (q1, qd1) = before, after
    mid_q, mid_qd = 0.5 * (q0 + q1), 0.5 * (qd0 + qd1)
    y = _controllers.regressor(model, mid_q, mid_qd, (qd1 - qd0) / dt)
    return with_friction(friction_velocity, y, mid_qd), tau, filt


def _pair_filtered(model, friction_velocity, lowpass, dt, filt, before, after, qdd_true, tau):
    q1, qd1 = after
    bandwidth, beta = lowpass
    yp, yn = filter_regressors(model, friction_velocity, q1, qd1)
    tau_f = beta * filt.torque + (1.0 - beta) * tau
    yp_f = beta * filt.momentum + (1.0 - beta) * 0.5 * (filt.momentum_prev + yp)
    yn_f = beta * filt.free + (1.0 - beta) * 0.5 * (filt.free_prev + yn)
    return bandwidth * (yp - yp_f) + yn_f, tau_f, FilterState(tau_f, yp_f, yn_f, yp, yn)


_PAIRS = {"true": _pair_true, "difference": _pair_difference, "filtered": _pair_filtered}


def pair_function(mode: str):
    """``regression_pair`` of one mode (one of ACCELERATIONS), without the mode argument."""
    if mode not in _PAIRS:
        raise ValueError(f"accel = {mode!r}; expected one of {ACCELERATIONS}")
    return _PAIRS[mode]


def regression_pair(mode: str, model: Model, friction_velocity, lowpass, dt, filt, before, after, qdd_true,
                    tau) -> tuple[jax.Array, jax.Array, FilterState | tuple]:
    """The pair (Y (4, n [+ FRICTION_COLUMNS]), tau (4,) N m) of one control period, and the filter's next state.

    before, after: the measured (q, qd) at the period's start and end; qdd_true (4,)
    the plant's acceleration at its start (mode "true" only); tau the measured
    torque held over it; lowpass the "filtered" mode's (a rad/s, exp(-a dt)); dt the period (s).
    """
    return pair_function(mode)(model, friction_velocity, lowpass, dt, filt, before, after, qdd_true, tau)
