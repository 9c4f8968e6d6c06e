"""One control step of the adaptive loop, as named stages in the order the data flows.

``command`` (the controller's torque, held over the period) -> ``advance`` (the
plant's substeps under it) -> ``measure`` (the state as the sensors see it) ->
``estimate`` (the regression pair and the estimator's update) -> ``settle``
(a diverged leg frozen) -> ``record`` (the step's ``Log`` row). ``step_function``
chains them; ``rollout_segment``'s scan and the kernels' ``rollout_legs`` both
drive it. Every variant (controller, estimator, acceleration mode, plant) is
chosen once, by name, where ``make_laws`` builds the step's ``Laws``.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxleg import (_controllers, _estimators, _inertia, _linalg, _measurement, _mjx_plant, _physical, _plant,
                    _truth)
from jaxleg._controllers import Model
from jaxleg._errors import ConfigError
from jaxleg._loop_config import LoopConfig, LoopSettings
from jaxleg._dims import FRICTION_KINDS
from jaxleg._measurement import FilterState
from jaxleg._params import LegParams
from jaxleg._robot import RobotParams, joints_of
from jaxleg._truth import Truth


class Setup(NamedTuple):
    """What every control step needs from the configuration and the nominal leg, derived once (``make_setup``).

    Pass it where a function takes ``p_nom`` to share it between calls (the Monte
    Carlo and the tuning build it once per run).
    """

    model: Model  # the nominal leg (lengths and gravity taken as known) and the basis pi = basis theta
    truth: Truth  # the identifiable projector and the least-squares fit of a leg
    theta_nom: jax.Array  # (n [+ 3 nv],) the nominal leg's estimate, friction coefficients 0


def check_robot(config: LoopConfig, p_nom) -> None:
    """What a robot's loop cannot take, refused by field (ConfigError): the leg's CoM parametrisation. A leg
    passes."""
    if isinstance(p_nom, RobotParams) and config.params == "com":
        raise ConfigError("LoopConfig.params", f"'com' for the robot {p_nom.robot.name!r}; expected 'inertial' or "
                          "'base' (the CoM parametrisation is the paper's leg's)")


def friction_width(config: LoopConfig, p_nom) -> int:
    """The friction columns config estimates on p_nom's joints: FRICTION_KINDS per joint (12 on the leg), or 0."""
    return FRICTION_KINDS * joints_of(p_nom) if config.friction_columns else 0


def make_setup(config: LoopConfig, p_nom: LegParams) -> Setup:
    """The ``Setup`` of config's parametrisation (and friction columns) on the nominal leg p_nom (or robot)."""
    check_robot(config, p_nom)
    model = _controllers.make_model(config.params, p_nom)
    extra = jnp.zeros(friction_width(config, p_nom), p_nom.mass.dtype)
    return Setup(model, _truth.make_truth(model), jnp.concatenate([_controllers.nominal_theta(config.params, p_nom),
                                                                     extra]))


def as_setup(config: LoopConfig, nominal: LegParams | Setup) -> Setup:
    """nominal if it is a ``Setup`` (checked against config's shapes), else ``make_setup(config, nominal)``."""
    if not isinstance(nominal, Setup):
        return make_setup(config, nominal)
    n = _controllers.nominal_theta(config.params, nominal.model.p_nom).shape[0]
    width = n + friction_width(config, nominal.model.p_nom)
    if nominal.model.basis.shape[-1] != n or nominal.theta_nom.shape[-1] != width:
        raise ValueError(f"setup: theta_nom of {nominal.theta_nom.shape[-1]} parameters and a basis of "
                         f"{nominal.model.basis.shape[-1]}; expected {width} and {n} for params = {config.params!r}, "
                         f"friction_columns = {config.friction_columns} (build it with make_setup(config, p_nom))")
    return nominal


class Log(NamedTuple):
    """One row per control step k (leading axis K = n_steps)."""

    t: jax.Array  # (K,) s
    q: jax.Array  # (K, 4) rad, true state at t[k]
    qd: jax.Array  # (K, 4) rad/s
    qdd: jax.Array  # (K, 4) rad/s^2, the plant's true acceleration at t[k]
    q_ref: jax.Array  # (K, 4) rad
    tau: jax.Array  # (K, 4) N m, held over [t[k], t[k+1])
    theta_hat: jax.Array  # (K, n [+ 3 nv]) the estimate tau[k] was computed with
    theta_true: jax.Array  # (K, n [+ 3 nv]) the plant's parameters in the same parametrisation
    trace_p: jax.Array  # (K,) trace of the estimator's covariance
    pred_error: jax.Array  # (K,) N m, |tau - Y theta_hat| of step k's regression pair, before its update
    rel_error: jax.Array  # (K,) |theta_hat - theta_true| / |theta_true| on the model's identifiable combinations
    physical: jax.Array  # (K,) bool, basis @ theta_hat is a physical leg (jaxleg.is_physical; not for "base")
    diverged: jax.Array  # (K,) bool, set from the first non-finite or too-fast state on


class LoopState(NamedTuple):
    """What one control step hands the next: a run can stop and resume between any two steps."""

    q: jax.Array  # (4,) rad, the plant's true state
    qd: jax.Array  # (4,) rad/s
    q_meas: jax.Array  # (4,) rad, as measured
    qd_meas: jax.Array  # (4,) rad/s
    est: NamedTuple  # the estimator's state (its own type: jaxleg.RLSState, SqrtRLSState, ...)
    filt: FilterState | tuple  # the "filtered" mode's filter, else ()
    diverged: jax.Array  # () bool


class PlantKind(NamedTuple):
    """How the loop makes its plant: a leg's two plants (before and after the grasp), the choice between them, and
    the ``Plant`` of the chosen one under the settings' effects."""

    legs: Callable  # legs(p_true, p_payload, effects) -> (before, after), a pytree per leg
    choose: Callable  # choose(grasped, before, after) -> chosen
    plant: Callable  # plant(chosen, effects) -> Plant


def plant_kind(config: LoopConfig, mjx_model=None, unroll: bool = False) -> PlantKind:
    """config.plant's ``PlantKind``: "jax" integrates the leg here, "mjx" steps per-leg copies of mjx_model."""
    choose_tree = lambda grasped, before, after: jax.tree.map(lambda x, y: jnp.where(grasped, y, x), before, after)

    def jax_kind():
        plant = lambda p, effects: _plant.jax_plant(p, config.plant_dt, config.substeps, config.integrator, effects,
                                                    unroll)
        return PlantKind(lambda p, p_payload, effects: (p, p_payload), choose_tree, plant)

    def mjx_kind():
        if mjx_model is None:
            raise ValueError("config.plant = 'mjx' needs mjx_model=jaxleg.mjx_base_model(p_nom, config)")
        data = _mjx_plant.make_data(mjx_model)
        legs = lambda p, p_payload, effects: tuple(_mjx_plant.leg_model(mjx_model, x, effects) for x in (p, p_payload))
        return PlantKind(legs, _mjx_plant.choose, lambda m, effects: _mjx_plant.mjx_plant(m, data, config.substeps,
                                                                                          effects))
    return {"jax": jax_kind, "mjx": mjx_kind}[config.plant]()


class Laws(NamedTuple):
    """What every leg's step shares, each variant chosen by name once (``make_laws``)."""

    controller: _controllers.Controller
    estimator: _estimators.Estimator
    pair: Callable  # _measurement.regression_pair of config.accel's mode
    plant: PlantKind
    friction_velocity: jax.Array | None  # () rad/s, the friction columns' smoothing speed; None without them
    dt: jax.Array  # () s, the control period
    decay: jax.Array  # () exp(-a dt), the "filtered" mode's per-period decay


def make_estimator(config: LoopConfig, setup: Setup, settings: LoopSettings) -> _estimators.Estimator:
    """config.estimator with the settings' hyperparameters, sized for setup's model ("rls-physical": its bodies)."""
    est = settings.estimator
    sizes = {"inertial": setup.model.basis.shape[0]} if config.estimator == "rls-physical" else {}
    return _estimators.make_estimator(config.estimator, forgetting=est.forgetting, noise=est.noise_weight, p0=est.p0,
                                      max_trace=est.max_trace, **sizes)


def friction_velocity(config: LoopConfig, settings: LoopSettings):
    """The plant's friction smoothing speed (rad/s) where the regressor has friction columns, else None."""
    return settings.effects.friction_velocity if config.friction_columns else None


def make_laws(config: LoopConfig, setup: Setup, reference, settings: LoopSettings, mjx_model=None,
              unroll: bool = False) -> Laws:
    """The step's ``Laws`` for config on setup's model, the reference and the settings (mjx_model: as ``rollout``)."""
    dt = jnp.asarray(config.control_dt, setup.theta_nom.dtype)
    controller = _controllers.loop_controller(config.controller, setup.model, reference, config.hold_compensation)
    return Laws(controller, make_estimator(config, setup, settings), _measurement.pair_function(config.accel),
                plant_kind(config, mjx_model, unroll), friction_velocity(config, settings), dt,
                jnp.exp(-settings.sensor.filter_bandwidth * dt))


class PlantLeg(NamedTuple):
    """What a run derives from the plant's leg: its parameters and plants before and after the grasp."""

    theta_before: jax.Array  # (n [+ 3 nv],) the plant's parameters before the grasp ...
    theta_after: jax.Array  # ... and after it
    scale_before: jax.Array  # () |P theta_before[:n]|, the relative error's denominator before the grasp ...
    scale_after: jax.Array  # ... and after it
    plants: tuple  # (before, after) of laws.plant.legs: the legs, or their MJX models


def plant_leg(config: LoopConfig, setup: Setup, laws: Laws, p_true: LegParams, settings: LoopSettings) -> PlantLeg:
    """The plant leg's part of a run. With friction columns the plant's damping, Coulomb friction and sensor bias
    follow the inertial part."""
    p_payload = _inertia.attach_payload(p_true, settings.scenario.payload_mass)
    effects = settings.effects
    extra = (jnp.concatenate([effects.damping, effects.friction, effects.sensor_bias]) if config.friction_columns
             else jnp.zeros(0, p_true.mass.dtype))
    full = lambda p: jnp.concatenate([_truth.true_theta(config, setup.model, p, setup.truth),
                                      extra.astype(p_true.mass.dtype)])
    before, after = full(p_true), full(p_payload)
    n = setup.model.basis.shape[1]
    scale = lambda theta: _truth.projected_norm(setup.truth.projector, theta[:n])
    return PlantLeg(before, after, scale(before), scale(after), laws.plant.legs(p_true, p_payload, effects))


def command(setup: Setup, laws: Laws, settings: LoopSettings, reference, state: LoopState, t) -> jax.Array:
    """The torque (4,) N m held over [t, t + dt): the controller's at the measured state, plus the estimated
    viscous and Coulomb friction (not the offset) where the model has friction columns."""
    n, theta_hat, gains = setup.model.basis.shape[1], state.est.theta_hat, settings.gains
    tau = laws.controller.torque(setup.model, theta_hat[:n], gains, state.q_meas, state.qd_meas, reference, t,
                                 laws.dt)
    if laws.friction_velocity is None:
        return tau
    columns = _measurement.friction_columns(laws.friction_velocity, state.qd_meas, offset=False)
    return jnp.clip(tau + _linalg.matmul(columns, theta_hat[n:]), -gains.torque_limit, gains.torque_limit)


def advance(laws: Laws, leg: PlantLeg, settings: LoopSettings, state: LoopState, tau, grasped):
    """The plant's period under tau: ((q, qd) at its end, the true acceleration (4,) rad/s^2 at its start)."""
    plant = laws.plant.plant(laws.plant.choose(grasped, *leg.plants), settings.effects)
    return plant.step((state.q, state.qd), tau)


def measure(settings: LoopSettings, draw, k, q, qd):
    """The plant's state q, qd (4,) after control step k - 1 as measured (``_measurement.measure``)."""
    return _measurement.measure(settings.sensor.q_noise, settings.sensor.qd_noise, draw, k, q, qd)


def estimate(setup: Setup, laws: Laws, settings: LoopSettings, state: LoopState, measured, qdd_true, tau, ref):
    """The step's regression pair and the estimator's update on it: (estimator state, filter state, Measurement).

    measured: (q, qd) as measured at the period's end; the torque sensor adds its bias to tau.
    """
    lowpass = (settings.sensor.filter_bandwidth, laws.decay)
    y, tau_reg, filt = laws.pair(setup.model, laws.friction_velocity, lowpass, laws.dt, state.filt,
                                 (state.q_meas, state.qd_meas), measured, qdd_true, tau + settings.effects.sensor_bias)
    measurement = laws.controller.signals(setup.model, settings.gains, state.q_meas, state.qd_meas, ref, laws.dt,
                                          _estimators.Measurement(y, tau_reg))
    return laws.estimator.update(state.est, measurement), filt, measurement


def settle(state: LoopState, new: LoopState, speed_limit) -> LoopState:
    """new, or state again (flagged diverged) from the first step whose state or estimate is non-finite or a joint
    faster than speed_limit (rad/s) on."""
    finite = jnp.all(jnp.isfinite(new.q)) & jnp.all(jnp.isfinite(new.qd)) & jnp.all(jnp.isfinite(new.est.theta_hat))
    diverged = state.diverged | ~finite | jnp.any(jnp.abs(new.qd) > speed_limit)
    return jax.tree.map(lambda n, o: jnp.where(diverged, o, n), new._replace(diverged=diverged),
                        state._replace(diverged=diverged))


def record(setup: Setup, laws: Laws, leg: PlantLeg, state: LoopState, measurement, t, ref, tau, qdd_true,
           grasped) -> Log:
    """The step's ``Log`` row, of the state it started from."""
    n, theta_hat = setup.model.basis.shape[1], state.est.theta_hat
    theta_true = jnp.where(grasped, leg.theta_after, leg.theta_before)
    error = _truth.projected_norm(setup.truth.projector, theta_hat[:n] - theta_true[:n])
    prediction = measurement.torque - _linalg.matmul(measurement.regressor, theta_hat)
    return Log(t=t, q=state.q, qd=state.qd, qdd=qdd_true, q_ref=ref.q, tau=tau, theta_hat=theta_hat,
               theta_true=theta_true, trace_p=laws.estimator.covariance_trace(state.est),
               pred_error=jnp.linalg.norm(prediction),
               rel_error=error / jnp.where(grasped, leg.scale_after, leg.scale_before),
               physical=_physical.is_physical(_linalg.matmul(setup.model.basis, theta_hat[:n])),
               diverged=state.diverged)


def step_function(setup: Setup, laws: Laws, leg: PlantLeg, reference, settings: LoopSettings, draw):
    """One leg's control step ``step(state, k) -> (state, Log row)``: ``rollout_segment``'s scan body.

    draw(k): the standard normal draws of the measurement after step k - 1 (``_measurement.standard_noise``).
    """
    def step(state: LoopState, k):
        t = k.astype(laws.dt.dtype) * laws.dt
        ref, grasped = reference(t), t >= settings.scenario.payload_time
        tau = command(setup, laws, settings, reference, state, t)
        (q1, qd1), qdd_true = advance(laws, leg, settings, state, tau, grasped)
        measured = measure(settings, draw, k + 1, q1, qd1)
        est, filt, measurement = estimate(setup, laws, settings, state, measured, qdd_true, tau, ref)
        new = settle(state, LoopState(q1, qd1, *measured, est, filt, state.diverged), settings.speed_limit)
        return new, record(setup, laws, leg, state, measurement, t, ref, tau, qdd_true, grasped)
    return step
