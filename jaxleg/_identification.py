"""Offline identification: weighted least squares over a recorded run (with optional joint friction)
and a trajectory-matching fit through the simulation.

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
import numpy as np

from jaxleg import _controllers, _linalg, _physical, _plant, _xla
from jaxleg._regressors import friction_regressor
from jaxleg._loop_config import LoopConfig
from jaxleg._controllers import Model

class Fit(NamedTuple):
    """An offline least-squares fit."""

    theta: jax.Array  # (n,) the model's parameters (minimum norm outside the identifiable combinations)
    friction: jax.Array | None  # (8,) (b_1..b_4 N m s/rad, f_1..f_4 N m), or None without friction columns
    projector: jax.Array  # (n, n) onto the combinations of theta the data determine
    residual_std: jax.Array  # (4,) N m, per joint, of the final fit
    rank: jax.Array  # () int, of the stacked regressor (theta and friction together)


def stacked_regressor(model: Model, q, qd, qdd, friction_velocity=None) -> jax.Array:
    """Y (K, 4, n [+ 8]) of the model at K samples (each (K, 4)), friction columns appended if a velocity is
    given; a robot's (K, nv, n [+ 2 nv])."""
    y = jax.vmap(lambda q, qd, qdd: _controllers.regressor(model, q, qd, qdd))(q, qd, qdd)
    if friction_velocity is None:
        return y
    return jnp.concatenate([y, jax.vmap(lambda v: friction_regressor(v, friction_velocity))(qd)], axis=2)


def _svd_solve(a, b):
    """Minimum-norm least squares of a x = b; returns (x, orthonormal rows spanning a's row space, rank)."""
    u, s, vt = jnp.linalg.svd(a, full_matrices=False)
    keep = s > max(a.shape) * jnp.finfo(a.dtype).eps * s[0]
    x = _linalg.matmul(vt.T, jnp.where(keep, _linalg.matmul(u.T, b) / jnp.where(keep, s, 1.0), 0.0))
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
    weights = jnp.ones(tau.shape[-1], y.dtype)  # per joint
    x, _, rank = _svd_solve(*_weighted(y, tau, weights))
    if weighted:
        std = jnp.sqrt(jnp.mean((tau - _linalg.einsum("kmp,p->km", y, x)) ** 2, axis=0))
        weights = 1.0 / jnp.maximum(std, jnp.maximum(jnp.max(std) * 1e-6, jnp.finfo(y.dtype).tiny))
        x, _, rank = _svd_solve(*_weighted(y, tau, weights))
    rows = _svd_solve(*_weighted(y[..., :n], tau, weights))[1]  # what the data say about theta alone
    resid = tau - _linalg.einsum("kmp,p->km", y, x)
    return Fit(x[:n], x[n:] if friction_velocity is not None else None, _linalg.matmul(rows.T, rows),
               jnp.sqrt(jnp.mean(resid**2, axis=0)), rank)


class TrajectoryFit(NamedTuple):
    """A trajectory-matching fit (``trajectory_fit``)."""

    theta: jax.Array  # (n,) the model's parameters of the lowest loss seen
    losses: np.ndarray  # (iters + 1,) the loss before each step and after the last


def _window_loss(theta, model: Model, q, qd, tau, scale, dt, substeps, integrator):
    """Mean squared state mismatch, in units of scale, of the model leg simulated window by window.

    q, qd: (W, H + 1, 4) recorded states at the holds of W windows; tau: (W, H, 4) the held torques.
    """
    p = _physical.params_from_inertial(model.p_nom, _linalg.matmul(model.basis, theta))

    def hold(state, tau_k):
        def sub(state, _):
            return _plant.plant_step(p, state[0], state[1], tau_k, dt, integrator)[:2], None
        state = jax.lax.scan(sub, state, None, length=substeps)[0]
        return state, state

    def window(q, qd, tau):
        _, (qs, qds) = jax.lax.scan(hold, (q[0], qd[0]), tau)
        return jnp.stack([qs - q[1:], qds - qd[1:]]) / scale[:, None, None]

    return jnp.mean(jax.vmap(window)(q, qd, tau) ** 2)


def trajectory_fit(config: LoopConfig, model: Model, q, qd, tau, *, theta0=None, window: int = 5,
                   iters: int = 200, method: str = "adam", learning_rate=None, physical: bool = False,
                   progress: bool = True) -> TrajectoryFit:
    """The model's parameters that make the simulated leg reproduce a recorded run, by Adam (optax).

    The run (q, qd, tau: (K, 4) at the control steps, as in a Log, the torque
    held over each control period) is cut into windows of ``window`` control
    periods. Each window is simulated from its recorded start under the
    recorded torques with the config's integrator and plant rate, and the loss
    is the mean squared mismatch of q and qd at every hold, each scaled by its
    recorded standard deviation. Short windows keep the loss smooth (an open-
    loop simulation of the whole run drifts chaotically). Unlike
    ``least_squares`` it needs no accelerations.

    ``method``: "adam" (optax's Adam, learning rate 0.005 by default) or
    "lbfgs" (optax's L-BFGS with its zoom line search, learning rate None: the
    line search chooses). L-BFGS needs about 10x fewer iterations for the same
    loss, but its line search compiles and evaluates the simulation several
    times per step (on a 2-core CPU, 60 control steps: 40 L-BFGS steps 206 s,
    150 Adam steps about 60 s).

    ``physical=True`` (params "inertial" only) optimises log-Cholesky
    coordinates instead (``from_log_cholesky``), so every iterate is a
    physical leg; theta0 must then be physical. Returns the iterate of the
    lowest loss and every loss.
    """
    import optax
    from tqdm.auto import tqdm

    if not (isinstance(window, int) and 1 <= window < q.shape[0]):
        raise ValueError(f"window = {window!r}; expected an integer in [1, {q.shape[0] - 1}] control periods")
    if not (isinstance(iters, int) and iters >= 0):
        raise ValueError(f"iters = {iters!r}; expected an integer >= 0")
    if method not in ("lbfgs", "adam"):
        raise ValueError(f"method = {method!r}; expected 'lbfgs' or 'adam'")
    learning_rate = (None if method == "lbfgs" else 0.005) if learning_rate is None else learning_rate
    if learning_rate is not None and not learning_rate > 0:
        raise ValueError(f"learning_rate = {learning_rate!r}; expected > 0 or None")
    n = model.basis.shape[1]
    if physical and n != model.basis.shape[0]:
        raise ValueError(f"physical = True with {n} parameters; expected the {model.basis.shape[0]} inertial "
                         "parameters (params='inertial')")
    starts = jnp.arange(0, q.shape[0] - window, window)
    take = lambda x, length: jax.vmap(lambda s: jax.lax.dynamic_slice_in_dim(x, s, length))(starts)
    qw, qdw, tauw = take(q, window + 1), take(qd, window + 1), take(tau, window)
    scale = jnp.stack([jnp.std(q), jnp.std(qd)])
    theta0 = _controllers.nominal_theta(config.params, model.p_nom) if theta0 is None else theta0
    to_theta = _physical.from_log_cholesky if physical else (lambda x: x)
    x = _physical.to_log_cholesky(theta0) if physical else theta0
    if not bool(jnp.all(jnp.isfinite(x))):
        raise ValueError("theta0 is not a physical leg; expected one for physical=True")
    loss = lambda x: _window_loss(to_theta(x), model, qw, qdw, tauw, scale, config.plant_dt, config.substeps,
                                  config.integrator)
    optimiser = optax.lbfgs(learning_rate) if method == "lbfgs" else optax.chain(optax.zero_nans(),
                                                                                 optax.adam(learning_rate))
    value_and_grad = optax.value_and_grad_from_state(loss) if method == "lbfgs" else jax.value_and_grad(loss)

    @_xla.jit
    def step(x, opt_state):
        if method == "lbfgs":
            value, grad = value_and_grad(x, state=opt_state)
            updates, opt_state = optimiser.update(grad, opt_state, x, value=value, grad=grad, value_fn=loss)
        else:
            value, grad = value_and_grad(x)
            updates, opt_state = optimiser.update(grad, opt_state, x)
        return optax.apply_updates(x, updates), opt_state, value

    opt_state = optimiser.init(x)
    losses, best = [], x
    bar = tqdm(range(iters + 1), desc="trajectory fit", disable=not progress)
    for i in bar:
        new, new_state, value = step(x, opt_state)
        losses.append(float(value))
        if np.isfinite(losses[-1]) and losses[-1] <= np.nanmin(losses):
            best = x
        bar.set_postfix(loss=f"{losses[-1]:.4g}")
        x, opt_state = new, new_state
    return TrajectoryFit(to_theta(best), np.asarray(losses))
