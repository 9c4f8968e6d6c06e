"""The plant's parameters in the model's parametrisation, and the combinations the torques identify.

The model's parameters theta (n,) map to inertial parameters by pi = basis theta.
Torques see only some combinations of theta (the identifiable subspace, from the
stacked regressor at fixed random states); estimates are compared with the
plant's parameters on those combinations alone. Under the paper's 5-parameter
CoM parametrisation a plant whose masses or inertias differ from the nominal
leg's has no exact theta: its "truth" is then the least-squares theta whose
torques best match its own at the same states.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg import _base, _inertia, _linalg, _newton_euler, _regressors, _xla
from jaxleg._controllers import Model
from jaxleg._params import LegParams
from jaxleg._robot import RobotParams
from jaxleg._types import Projector, Scalar, Theta

N_FIT_STATES = 32  # random states whose stacked regressor defines identifiability and fitted truths
_FIT_SEED = 20240601


@functools.cache
def _fit_states() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fixed fit states (q, qd, qdd), each (N_FIT_STATES, 4) float64, in ``random_states``' ranges
    but drawn by NumPy: constants, so no PRNG is compiled into the loop."""
    rng = np.random.default_rng(_FIT_SEED)
    limit = np.array([np.pi, _regressors.Q_Y_MAX, np.pi, np.pi])
    shape = (N_FIT_STATES, 4)
    return (rng.uniform(-1, 1, shape) * limit, rng.uniform(-_regressors.QD_MAX, _regressors.QD_MAX, shape),
            rng.uniform(-_regressors.QDD_MAX, _regressors.QDD_MAX, shape))


class Truth(NamedTuple):
    """The model's identifiable combinations and its least-squares fit of any leg."""

    projector: jax.Array  # (n, n) onto the identifiable combinations of theta
    stacked: jax.Array  # (4 N_FIT_STATES, 20) the inertial regressor stacked over the fit states
    pinv: jax.Array  # (n, 4 N_FIT_STATES) pseudo-inverse of the same under the model's parametrisation


@_xla.jit
def make_truth(model: Model) -> Truth:
    """The projector and the fit of ``model`` (its nominal leg's lengths and gravity, its basis).

    Jitted: a Monte Carlo's setup and its summary ask for it once a run, and a study's cells for the same models
    (traced eagerly, it was some 0.4 s a call of Python dispatch)."""
    p = model.p_nom
    states = _base.fit_states(p.robot, N_FIT_STATES, _FIT_SEED) if isinstance(p, RobotParams) else _fit_states()
    q, qd, qdd = (jnp.asarray(x, p.mass.dtype) for x in states)
    columns = jnp.eye(model.basis.shape[0], dtype=q.dtype)
    y = jax.vmap(_newton_euler.torque_columns, (None, None, 0, 0, 0))(p, columns, q, qd, qdd)
    y = y.reshape(-1, columns.shape[0])
    ym = _linalg.matmul(y, model.basis)
    u, s, vt = jnp.linalg.svd(ym, full_matrices=False)
    keep = s > max(ym.shape) * jnp.finfo(ym.dtype).eps * s[0] * 10.0
    basis = vt * keep[:, None]
    pinv = _linalg.matmul(vt.T * jnp.where(keep, 1.0 / jnp.where(keep, s, 1.0), 0.0), u.T)
    return Truth(_linalg.matmul(basis.T, basis), y, pinv)


def true_theta(config, model: Model, p: LegParams, truth: Truth | None = None) -> Theta:
    """The plant p's parameters under the model's parametrisation ``config.params``, (n,).

    "inertial": inertial_parameters(p). "com": the least-squares theta whose
    torques best match p's over fixed random states; exactly
    com_parameters(p) / com_parameters(p_nom) when p differs from the nominal
    leg only in its CoM distances. ``truth``: ``make_truth(model)``, computed here if None.
    """
    if config.params == "inertial":
        return _inertia.inertial_parameters(p)
    truth = make_truth(model) if truth is None else truth
    return _linalg.matmul(truth.pinv, _linalg.matmul(truth.stacked, _inertia.inertial_parameters(p)))


def projected_norm(projector: Projector, theta: Theta) -> Scalar:
    """|P theta|, P (n, n) onto the identifiable combinations, theta (..., n); (...,)."""
    # elementwise, no matrix product; a row at a time, so a leg's kernel holds one row's products at once
    return jnp.linalg.norm(jnp.stack([jnp.sum(row * theta, axis=-1) for row in projector], axis=-1), axis=-1)


def relative_error(projector: Projector, theta_hat: Theta, theta_true: Theta) -> Scalar:
    """|P (theta_hat - theta_true)| / |P theta_true|, P (n, n) onto the identifiable combinations; (...,)."""
    return projected_norm(projector, theta_hat - theta_true) / projected_norm(projector, theta_true)
