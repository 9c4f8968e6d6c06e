"""The adaptive control loop as one jitted ``lax.scan``: reference -> controller -> plant -> estimator.

Time runs in control steps of ``control_dt`` s (100 Hz by default). In step k
the controller sees the measured state at t_k and the reference, its torque is
held (zero-order hold) over [t_k, t_k+1) while the plant takes ``substeps``
integration steps, and then the estimator takes one ``Measurement`` (the stages
of one step are in ``_step``). What every step needs from the configuration and
the nominal leg is derived once (``Setup``).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxleg import _measurement, _mjx_plant, _settings_check, _step, _trajectories
from jaxleg._loop_config import LoopConfig, LoopSettings
from jaxleg._params import LegParams
from jaxleg._robot import RobotParams, joints_of
from jaxleg._step import Log, LoopState, Setup, as_setup
from jaxleg._types import Key, Theta

FRICTION_PRIOR = 1.0  # prior variance of each friction coefficient, (N m s/rad)^2 or (N m)^2, whatever p0 is


def mjx_base_model(p_nom: LegParams, config: LoopConfig, impl: str = "jax"):
    """The MJX model template for ``rollout(..., mjx_model=...)``: ``to_mjcf(p_nom)`` at config's plant rate.

    ``impl`` is MJX's implementation: "jax", or "warp" (MuJoCo Warp, float32 only;
    needs the ``warp-lang`` package that mujoco-mjx names).
    """
    return _mjx_plant.base_model(p_nom, config.plant_dt, config.integrator, impl)


def initial_state(config: LoopConfig, p_true: LegParams, p_nom: LegParams | Setup, reference, settings: LoopSettings,
                  key: Key, theta_hat0: Theta | None = None) -> LoopState:
    """The loop's state at t = 0: the plant at reference(0), the estimate at theta_hat0 (default nominal).

    Arguments as in ``rollout`` (p_true is not read: every plant starts at the reference).
    """
    del p_true
    setup = as_setup(config, p_nom)
    dtype = setup.theta_nom.dtype
    theta0 = setup.theta_nom if theta_hat0 is None else theta_hat0
    ref0 = reference(jnp.zeros((), dtype))
    q_meas0, qd_meas0 = _measurement.measure(settings.sensor.q_noise, settings.sensor.qd_noise,
                                             _measurement.noise_source(key, dtype, ref0.q.shape[-1]), 0, ref0.q,
                                             ref0.qd)
    filt = _measurement.initial_filter(config.accel, setup.model, _step.friction_velocity(config, settings), q_meas0,
                                       qd_meas0)
    # The prior covers the identifiable combinations only, so forgetting cannot wind P up elsewhere. The
    # friction columns' coefficients (all identifiable once the joints move both ways) get a prior variance of
    # FRICTION_PRIOR, not p0's vague one: with p0 = 1e6 the first few pairs, in which Coulomb and offset columns
    # are alike, put several N m into each, and computed torque compensating that much diverged.
    n, extra = setup.truth.projector.shape[0], theta0.shape[0] - setup.truth.projector.shape[0]
    prior = jnp.zeros((n + extra, n + extra), dtype).at[:n, :n].set(setup.truth.projector)
    friction_scale = jnp.sqrt(FRICTION_PRIOR / settings.estimator.p0) * jnp.eye(extra, dtype=dtype)
    est0 = _step.make_estimator(config, setup, settings).init(theta0, prior.at[n:, n:].set(friction_scale))
    return LoopState(ref0.q, ref0.qd, q_meas0, qd_meas0, est0, filt, jnp.zeros((), bool))


def _segment_step(config: LoopConfig, setup: Setup, p_true: LegParams, reference, settings: LoopSettings,
                  key: jax.Array, mjx_model, unroll: bool):
    laws = _step.make_laws(config, setup, reference, settings, mjx_model, unroll)
    leg = _step.plant_leg(config, setup, laws, p_true, settings)
    return _step.step_function(setup, laws, leg, reference, settings,
                               _measurement.noise_source(key, setup.theta_nom.dtype, joints_of(setup.model.p_nom)))


def _segment(config: LoopConfig, setup: Setup, p_true: LegParams, reference, settings: LoopSettings, key: jax.Array,
             state: LoopState, k0, mjx_model, unroll: bool) -> tuple[LoopState, Log]:
    step = _segment_step(config, setup, p_true, reference, settings, key, mjx_model, unroll)
    return jax.lax.scan(step, state, k0 + jnp.arange(config.n_steps))


def segment_kept(config: LoopConfig, p_true: LegParams, setup: Setup, reference, settings: LoopSettings, key: Key,
                 state: LoopState, k0, keep, mjx_model=None, *, unroll: bool = False):
    """``rollout_segment`` keeping of each step's Log row only ``keep(row)`` (a pytree, stacked over the steps)
    and the last row whole: (state, kept, last row): a run of many legs need not hold every step's estimate (the
    Monte Carlo's statistics read scalars of each step). Arguments as in ``rollout_segment``, the setup built."""
    check_dtypes(p_true, setup, reference, settings)
    step = _segment_step(config, setup, p_true, reference, settings, key, mjx_model, unroll)
    steps = k0 + jnp.arange(config.n_steps)
    empty = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(step, state, steps[0])[1])

    def kept_step(carry, k):
        state, row = step(carry[0], k)
        return (state, row), keep(row)
    (state, last), kept = jax.lax.scan(kept_step, (state, empty), steps)
    return state, kept, last


def check_dtypes(p_true: LegParams, p_nom, reference, settings: LoopSettings) -> None:
    """At trace time (dtypes are static): the plant's leg, the reference and the settings in the nominal leg's
    dtype, else ValueError naming the argument (not a mismatch of the scan's carry, deep inside)."""
    nominal = p_nom.theta_nom.dtype if isinstance(p_nom, Setup) else p_nom.mass.dtype
    for name, tree in (("p_true", p_true), ("reference", reference), ("settings", settings)):
        found = {x.dtype for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating)}
        if found - {nominal}:
            raise ValueError(f"{name} is {', '.join(sorted(map(str, found)))}; expected {nominal}, p_nom's (build "
                             "every argument in one dtype)")


def check_inputs(p_nom: LegParams, reference, settings: LoopSettings) -> None:
    """Where a run of many legs starts (``run_monte_carlo``, ``tune``): one nominal leg, a reference its builder
    would accept, one concrete setting of each field, all in p_nom's dtype (ValueError naming the argument)."""
    if p_nom.mass.ndim != 1:
        raise ValueError(f"p_nom is a batch of legs (mass of shape {p_nom.mass.shape}); expected one nominal leg "
                         "(the run perturbs it)")
    check_dtypes(p_nom, p_nom, reference, settings)
    _trajectories.check_reference(reference, p_nom.robot.nv if isinstance(p_nom, RobotParams) else None)
    _settings_check.check_settings(settings)
    single = jax.tree.leaves(LoopSettings.default(p_nom.mass.dtype))
    if any(jnp.ndim(x) > jnp.ndim(y) for x, y in zip(jax.tree.leaves(settings), single)):
        raise ValueError("settings are batched; expected one setting of each field for the whole run")


@functools.partial(jax.jit, static_argnames=("config", "unroll"))
def rollout_segment(config: LoopConfig, p_true: LegParams, p_nom: LegParams | Setup, reference, settings: LoopSettings,
                    key: Key, state: LoopState, k0, mjx_model=None, *, unroll: bool = False
                    ) -> tuple[LoopState, Log]:
    """``config.n_steps`` control steps from ``state`` at step k0 (t = k0 control_dt); returns (state, Log).

    Segments chain exactly: ``rollout`` is ``initial_state`` followed by one
    segment, and splitting it into several gives the same numbers (the noise is
    keyed by the global step index). Arguments as in ``rollout``.
    """
    check_dtypes(p_true, p_nom, reference, settings)
    return _segment(config, as_setup(config, p_nom), p_true, reference, settings, key, state, k0, mjx_model, unroll)


@functools.partial(jax.jit, static_argnames=("config", "unroll"))
def rollout(config: LoopConfig, p_true: LegParams, p_nom: LegParams | Setup, reference, settings: LoopSettings,
            key: Key, theta_hat0: Theta | None = None, mjx_model=None, *, unroll: bool = False) -> Log:
    """Run the adaptive closed loop once; returns its Log.

    Args:
      config: static choices (``LoopConfig``); validate it first.
      p_true: the plant's leg (differs from p_nom in its inertial parameters).
      p_nom: the controller's nominal leg: lengths and gravity are taken as
        known, and the parameters start from it unless theta_hat0 is given.
        Or its ``Setup`` (``make_setup(config, p_nom)``), built once and shared.
      reference: a trajectory (``Quintic``, ``MultiSine`` or any pytree with
        ``__call__(t) -> Reference``); the plant starts at reference(0).
      settings: traced settings (``LoopSettings``): gains, estimator, noise,
        payload, plant-only effects.
      key: PRNG key for the measurement noise.
      theta_hat0: (n,) initial estimate; default the nominal leg's.
      mjx_model: for ``config.plant == "mjx"``, the template from
        ``mjx_base_model(p_nom, config)``; each leg's inertials are written into it.
      unroll: write RK4's four stages out (static; how it runs, not what: the
        same numbers, 1.6x faster on an H100, twice the compile time).

    Everything runs in one ``lax.scan``; vmap over p_true, theta_hat0 or
    settings for batches. A leg whose state turns non-finite or faster than
    settings.speed_limit is frozen and flagged in ``Log.diverged``. For runs in
    pieces, see ``initial_state`` and ``rollout_segment``.
    """
    check_dtypes(p_true, p_nom, reference, settings)
    setup = as_setup(config, p_nom)
    state = initial_state(config, p_true, setup, reference, settings, key, theta_hat0)
    return _segment(config, setup, p_true, reference, settings, key, state, 0, mjx_model, unroll)[1]
