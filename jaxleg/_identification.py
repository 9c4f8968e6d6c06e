"""Offline identification: weighted least squares over a recorded run, with optional joint friction.

The online estimators see one regression pair per control step; offline, the
whole run is stacked, Y theta = tau over all K steps (4K equations), and solved
at once. Only the identifiable combinations are determined by data; the
minimum-norm solution puts nothing in the directions no torque reveals, and
``Fit.projector`` lets results be compared on the identifiable part.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxleg import _controllers
from jaxleg._controllers import Model

N_FRICTION = 8  # viscous b_j and Coulomb f_j per joint


class Fit(NamedTuple):
    """An offline least-squares fit."""

    theta: jax.Array  # (n,) the model's parameters (minimum norm outside the identifiable combinations)
    friction: jax.Array | None  # (8,) (b_1..b_4 N m s/rad, f_1..f_4 N m), or None without friction columns
    projector: jax.Array  # (n, n) onto the combinations of theta the data determine
    residual_std: jax.Array  # (4,) N m, per joint, of the final fit
    rank: jax.Array  # () int, of the stacked regressor (theta and friction together)


def friction_regressor(qd: jax.Array, friction_velocity) -> jax.Array:
    """Columns (4, 8) for joint friction tau_f = b qd + f tanh(qd / v): [diag(qd), diag(tanh(qd / v))].

    The same smooth Coulomb model as ``PlantEffects`` (v = friction_velocity, rad/s).
    """
    return jnp.concatenate([jnp.diag(qd), jnp.diag(jnp.tanh(qd / friction_velocity))], axis=1)


def stacked_regressor(model: Model, q, qd, qdd, friction_velocity=None) -> jax.Array:
    """Y (K, 4, n [+ 8]) of the model at K samples (each (K, 4)), friction columns appended if a velocity is given."""
    y = jax.vmap(lambda q, qd, qdd: _controllers.regressor(model, q, qd, qdd))(q, qd, qdd)
    if friction_velocity is None:
        return y
    return jnp.concatenate([y, jax.vmap(lambda v: friction_regressor(v, friction_velocity))(qd)], axis=2)


def _svd_solve(a, b):
    """Minimum-norm least squares of a x = b; returns (x, orthonormal rows spanning a's row space, rank)."""
    u, s, vt = jnp.linalg.svd(a, full_matrices=False)
    keep = s > max(a.shape) * jnp.finfo(a.dtype).eps * s[0]
    x = vt.T @ jnp.where(keep, (u.T @ b) / jnp.where(keep, s, 1.0), 0.0)
    return x, vt * keep[:, None], jnp.sum(keep)


def _weighted(y, tau, weights):
    return (y * weights[None, :, None]).reshape(-1, y.shape[-1]), (tau * weights[None, :]).reshape(-1)


def least_squares(model: Model, q, qd, qdd, tau, *, friction_velocity=None, weighted: bool = True) -> Fit:
    """The model's parameters (and friction, if friction_velocity is given) from K samples of a run.

    q, qd, qdd, tau: (K, 4) rad, rad/s, rad/s^2, N m (e.g. a Log's q, qd, qdd, tau).
    ``weighted``: two passes, the second weighting each joint's equations by the
    inverse of its residual standard deviation in the first (Gautier's weighted
    least squares), so a noisy joint does not dominate.
    """
    n = model.basis.shape[1]
    y = stacked_regressor(model, q, qd, qdd, friction_velocity)
    weights = jnp.ones(4, y.dtype)
    x, _, rank = _svd_solve(*_weighted(y, tau, weights))
    if weighted:
        std = jnp.sqrt(jnp.mean((tau - jnp.einsum("kmp,p->km", y, x)) ** 2, axis=0))
        weights = 1.0 / jnp.maximum(std, jnp.maximum(jnp.max(std) * 1e-6, jnp.finfo(y.dtype).tiny))
        x, _, rank = _svd_solve(*_weighted(y, tau, weights))
    rows = _svd_solve(*_weighted(y[..., :n], tau, weights))[1]  # what the data say about theta alone
    resid = tau - jnp.einsum("kmp,p->km", y, x)
    return Fit(x[:n], x[n:] if friction_velocity is not None else None, rows.T @ rows,
               jnp.sqrt(jnp.mean(resid**2, axis=0)), rank)
