"""Gradient-based tuning of the adaptive loop: excitation, gains and estimator settings, with optax.

The whole closed loop (reference -> computed torque -> RK4 plant -> RLS) is
differentiable, so a loss over a batch of perturbed legs can be minimised by
gradient descent in the multi-sine's coefficients, the feedback gains, the
forgetting factor and the initial covariance. The quantities tuned live in
``Tunable``, unconstrained: gains and p0 as logarithms, the forgetting factor
through a sigmoid, so every step of the optimiser gives a valid loop. Joint
limits hold by the multi-sine's own construction (``MultiSine.scale``); speed
and torque limits enter the loss as penalties.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg import _closed_loop, _controllers, _linalg, _perturb, _step, _truth, _xla
from jaxleg._loop_config import LoopConfig, LoopSettings
from jaxleg._params import LegParams
from jaxleg._trajectories import MultiSine
from jaxleg._types import Keys, Scalar

LOSSES = ("error", "information")
FORGETTING_RANGE = 0.05  # lambda = 1 - FORGETTING_RANGE * sigmoid(x): lambda in (0.95, 1)


class Tunable(NamedTuple):
    """The tuned quantities, unconstrained (see ``apply``)."""

    sin_coef: jax.Array  # (4, H) rad, the multi-sine's sine coefficients
    cos_coef: jax.Array  # (4, H) rad
    log_kp: jax.Array  # (4,) log of kp (1/s^2)
    log_kd: jax.Array  # (4,) log of kd (1/s)
    forgetting_logit: jax.Array  # () lambda = 1 - FORGETTING_RANGE * sigmoid(forgetting_logit)
    log_p0: jax.Array  # () log of the initial covariance scale


class TuneConfig(NamedTuple):
    """Static choices of a tuning run."""

    loop: LoopConfig  # its n_steps is the training episode's length
    loss: str = "error"  # "error" (through the closed loop) or "information" (regressor log-det)
    tracking_weight: float = 10.0  # per rad^2 of mean squared tracking error
    limit_weight: float = 100.0  # per (rad/s)^2 or (N m)^2 of squared excess over a limit
    speed_limit: float = 3.0  # rad/s, on the reference's joint speeds
    torque_limit: float = 30.0  # N m, on the commanded torques


def tunable_from(reference: MultiSine, settings: LoopSettings) -> Tunable:
    """The Tunable of a multi-sine and settings (forgetting 1 maps to a large negative logit)."""
    lam = jnp.clip(settings.estimator.forgetting, 1.0 - FORGETTING_RANGE + 1e-6, 1.0 - 1e-7)
    u = (1.0 - lam) / FORGETTING_RANGE
    return Tunable(reference.sin_coef, reference.cos_coef, jnp.log(settings.gains.kp), jnp.log(settings.gains.kd),
                   jnp.log(u) - jnp.log1p(-u), jnp.log(settings.estimator.p0))


def apply(tunable: Tunable, reference: MultiSine, settings: LoopSettings) -> tuple[MultiSine, LoopSettings]:
    """The multi-sine and settings a Tunable stands for (everything else from the arguments)."""
    gains = settings.gains._replace(kp=jnp.exp(tunable.log_kp), kd=jnp.exp(tunable.log_kd))
    forgetting = 1.0 - FORGETTING_RANGE * jax.nn.sigmoid(tunable.forgetting_logit)
    return (reference._replace(sin_coef=tunable.sin_coef, cos_coef=tunable.cos_coef),
            settings.replace(gains=gains, forgetting=forgetting, p0=jnp.exp(tunable.log_p0)))


@_xla.jit(static_argnums=1)
def _value_and_grad(tunable, config, p_nom, reference, settings, legs, keys):
    return jax.value_and_grad(loss)(tunable, config, p_nom, reference, settings, legs, keys)


def _excess(x, limit):
    return jnp.mean(jax.nn.relu(jnp.abs(x) - limit) ** 2)


def _reference_samples(config: TuneConfig, reference: MultiSine):
    t = jnp.arange(config.loop.n_steps, dtype=reference.sin_coef.dtype) * config.loop.control_dt
    return jax.vmap(reference)(t)


def limit_penalty(config: TuneConfig, reference: MultiSine, tau=None) -> jax.Array:
    """Squared excess of the reference's joint speeds (and of torques tau, if given) over the limits."""
    samples = _reference_samples(config, reference)
    penalty = _excess(samples.qd, config.speed_limit)
    return penalty if tau is None else penalty + _excess(tau, config.torque_limit)


def loss(tunable: Tunable, config: TuneConfig, p_nom: LegParams, reference: MultiSine, settings: LoopSettings,
         legs: LegParams, keys: Keys) -> Scalar:
    """The tuning loss over a batch of legs (leading axis of ``legs`` and ``keys``).

    "error": mean over legs of log10 of the final relative parameter error, plus
    tracking_weight x the mean squared tracking error (rad^2), plus the limit
    penalties. "information": minus the mean log-eigenvalue of the nominal
    leg's information matrix (sum of Y^T Y along the reference) on the
    identifiable combinations, plus the speed penalty; no rollout needed.
    """
    ref, run_settings = apply(tunable, reference, settings)
    if config.loss == "information":
        return information_loss(config, p_nom, ref) + config.limit_weight * limit_penalty(config, ref)
    if config.loss != "error":
        raise ValueError(f"TuneConfig.loss = {config.loss!r}; expected one of {LOSSES}")

    setup = _step.make_setup(config.loop, p_nom)

    def one(p, key):
        log = _closed_loop.rollout(config.loop, p, setup, ref, run_settings, key)
        final = jnp.maximum(log.rel_error[-1], jnp.finfo(log.rel_error.dtype).tiny)
        return jnp.log10(final), jnp.mean((log.q - log.q_ref) ** 2), log.tau
    log_error, tracking, tau = jax.vmap(one)(legs, keys)
    return (jnp.mean(log_error) + config.tracking_weight * jnp.mean(tracking)
            + config.limit_weight * limit_penalty(config, ref, tau))


def information_loss(config: TuneConfig, p_nom: LegParams, reference: MultiSine) -> Scalar:
    """-mean log eigenvalue of (sum_k Y_k^T Y_k) / K on the identifiable combinations (the D-optimal design)."""
    model = _controllers.make_model(config.loop.params, p_nom)
    samples = _reference_samples(config, reference)
    y = jax.vmap(lambda r: _controllers.regressor(model, r.q, r.qd, r.qdd))(samples)
    info = _linalg.einsum("kmi,kmj->ij", y, y) / y.shape[0]
    projector = _truth.make_truth(model).projector
    rank = jnp.round(jnp.trace(projector))
    # eigenvalues of the information restricted to the identifiable subspace: the rest are
    # pushed to 1 (log 0) by adding the null-space projector
    eig = jnp.linalg.eigvalsh(_linalg.matmul(_linalg.matmul(projector, info), projector) + (jnp.eye(info.shape[0], dtype=info.dtype) - projector))
    return -jnp.sum(jnp.log(eig)) / rank


class TuneResult(NamedTuple):
    """What ``tune`` returns: the tuned excitation and settings, their Tunable, and the loss history."""

    reference: MultiSine
    settings: LoopSettings
    tunable: Tunable  # the iterate of the lowest loss
    losses: np.ndarray  # (iters + 1,) the loss before each step and after the last


def training_legs(p_nom: LegParams, legs: int, spread: float, seed: int, *, mass_spread: float = 0.0,
                  inertia_spread: float = 0.0):
    """The legs (and noise keys) a tuning run trains on, from its seed (spreads as ``perturb``'s)."""
    batch = _perturb.perturb(jax.random.key(seed), p_nom, legs, com_spread=spread, mass_spread=mass_spread,
                             inertia_spread=inertia_spread)
    keys = jax.vmap(lambda n: jax.random.fold_in(jax.random.key(seed + 1), n))(jnp.arange(legs))
    return batch, keys


def tune(config: TuneConfig, p_nom: LegParams, reference: MultiSine, settings: LoopSettings, legs: LegParams,
         keys: Keys, *, iters: int = 50, learning_rate: float = 0.02, progress: bool = True,
         callback: Callable[[int, float], None] | None = None) -> TuneResult:
    """Adam (optax) on ``loss`` for ``iters`` steps from the given multi-sine and settings.

    Non-finite gradients are zeroed for that step (``optax.zero_nans``), so one
    bad step cannot spoil the run. Returns the reference and settings of the
    lowest loss seen (Adam's iterates need not decrease monotonically) and the
    loss of every iterate.
    """
    import optax
    from tqdm.auto import tqdm

    if not isinstance(reference, MultiSine):
        raise ValueError(f"reference is a {type(reference).__name__}; expected a MultiSine (tune designs its "
                         "coefficients)")
    _closed_loop.check_inputs(p_nom, reference, settings)
    if not (isinstance(iters, int) and iters >= 0):
        raise ValueError(f"iters = {iters!r}; expected an integer >= 0")
    if not learning_rate > 0:
        raise ValueError(f"learning_rate = {learning_rate!r}; expected > 0")
    optimiser = optax.chain(optax.zero_nans(), optax.clip_by_global_norm(10.0), optax.adam(learning_rate))

    @_xla.jit
    def update(tunable, opt_state, grad):
        updates, opt_state = optimiser.update(grad, opt_state, tunable)
        return optax.apply_updates(tunable, updates), opt_state

    tunable = tunable_from(reference, settings)
    opt_state = optimiser.init(tunable)
    losses, best = [], tunable
    bar = tqdm(range(iters + 1), desc="tuning", disable=not progress)
    for i in bar:
        value, grad = _value_and_grad(tunable, config, p_nom, reference, settings, legs, keys)
        losses.append(float(value))
        if np.isfinite(losses[-1]) and losses[-1] <= np.nanmin(losses):
            best = tunable
        bar.set_postfix(loss=f"{losses[-1]:.4g}")
        if callback is not None:
            callback(i, losses[-1])
        if i < iters:
            tunable, opt_state = update(tunable, opt_state, grad)
    ref, tuned = apply(best, reference, settings)
    return TuneResult(ref, tuned, best, np.asarray(losses))


def grad_check(config: TuneConfig, p_nom, reference, settings, legs, keys, *, key=None, step=1e-5) -> float:
    """Relative error of jax.grad(loss) against a central difference along a random unit direction.

    Meaningful in float64 (the difference step is 1e-5 in the unconstrained variables).
    """
    tunable = tunable_from(reference, settings)
    key = jax.random.key(0) if key is None else key
    leaves, treedef = jax.tree.flatten(tunable)
    parts = jax.random.split(key, len(leaves))
    direction = jax.tree.unflatten(treedef, [jax.random.normal(k, x.shape, x.dtype) for k, x in zip(parts, leaves)])
    norm = jnp.sqrt(sum(jnp.sum(d**2) for d in jax.tree.leaves(direction)))
    direction = jax.tree.map(lambda d: d / norm, direction)
    f = lambda t: _value_and_grad(t, config, p_nom, reference, settings, legs, keys)  # tune()'s program
    _, grad = f(tunable)
    analytic = sum(jnp.sum(g * d) for g, d in zip(jax.tree.leaves(grad), jax.tree.leaves(direction)))
    shifted = lambda s: jax.tree.map(lambda x, d: x + s * d, tunable, direction)
    numeric = (f(shifted(step))[0] - f(shifted(-step))[0]) / (2 * step)
    return float(jnp.abs(analytic - numeric) / jnp.maximum(jnp.abs(numeric), 1e-12))


def evaluate_heldout(config, p_nom: LegParams, variants: dict, out) -> tuple[dict, dict]:
    """Each variant (name: (reference, settings)) run as the Monte Carlo ``config`` on the same held-out legs.

    Each runs afresh in ``out/heldout_<name>`` (its settings change from one tuning to the
    next, so nothing is resumed); one that is a symbolic link is refused (``FolderError``):
    nothing is removed or written through a link. Returns ({name: converged_fraction, converged_ci95,
    median_convergence_time_s (None: not reached), final_rel_error_p50, diverged},
    {name: LegStats}), every number over all of config's legs.
    """
    import shutil
    from pathlib import Path

    from jaxleg import _folder, montecarlo
    rows, stats_of = {}, {}
    for name, (reference, settings) in variants.items():
        folder = Path(out) / f"heldout_{name}"
        if folder.is_symlink():
            raise _folder.FolderError(f"{folder} is a symbolic link; nothing is written through one: remove it, or "
                                      "use another --out")
        shutil.rmtree(folder, ignore_errors=True)
        stats, _ = montecarlo.run_monte_carlo(config, p_nom, reference, settings, folder, progress=False)
        table = montecarlo.summary_of_table(montecarlo.leg_table(stats), config)
        rows[name] = {"converged_fraction": table["converged_fraction"], "converged_ci95": table["converged_ci95"],
                      "median_convergence_time_s": table["convergence_time_s"]["p50"],
                      "final_rel_error_p50": table["final_rel_error"]["p50"], "diverged": table["diverged"]}
        stats_of[name] = stats
    return rows, stats_of
