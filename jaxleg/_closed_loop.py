"""The adaptive control loop as one jitted ``lax.scan``: reference -> controller -> plant -> estimator.

Time runs in control steps of ``control_dt`` s (100 Hz by default). In step k
the controller sees the measured state at t_k and the reference, its torque is
held (zero-order hold) over [t_k, t_k+1) while the plant takes ``substeps``
integration steps, and then the estimator takes one ``Measurement``. What every
step needs from the configuration and the nominal leg is derived once (``Setup``).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxleg import (_controllers, _estimators, _inertia, _linalg, _measurement, _mjx_plant, _newton_euler, _physical,
                    _plant, _settings_check, _trajectories, _truth)
from jaxleg._controllers import Gains, Model
from jaxleg._defaults import CONTROL_DT
from jaxleg._errors import ConfigError
from jaxleg._groups import flat_fields, replace_grouped
from jaxleg._measurement import ACCELERATIONS, FRICTION_COLUMNS, FilterState
from jaxleg._params import LegParams
from jaxleg._plant import PlantEffects
from jaxleg._truth import Truth
from jaxleg._types import Key, Theta

PLANTS = ("jax", "mjx")
FRICTION_PRIOR = 1.0  # prior variance of each friction coefficient, (N m s/rad)^2 or (N m)^2, whatever p0 is


class LoopConfig(NamedTuple):
    """Static choices of a closed-loop run (hashable: a change recompiles)."""

    params: str = "com"  # "com" (the paper's 5) or "inertial" (the 20)
    controller: str = "ctc"  # see jaxleg.CONTROLLERS
    estimator: str = "rls-sqrt"  # see jaxleg.ESTIMATORS
    accel: str = "true"  # "true" plant acceleration, "difference" of velocities, "filtered" regressor
    integrator: str = "rk4"  # "rk4" or "euler" (semi-implicit)
    control_dt: float = CONTROL_DT  # s, the zero-order-hold period
    substeps: int = 10  # plant steps per control period (1 kHz by default)
    n_steps: int = 1000  # control steps (10 s by default)
    hold_compensation: bool = True  # "ctc" evaluated at the middle of each hold (see jaxleg.ctc)
    plant: str = "jax"  # "jax" (forward_dynamics_ne integrated here) or "mjx" (MuJoCo MJX steps)
    friction_columns: bool = False  # estimate viscous, Coulomb and offset torques per joint too (FRICTION_COLUMNS)

    def validate(self) -> "LoopConfig":
        """Raise ValueError naming the first bad field; return self."""
        choices = dict(params=_controllers.PARAMETRISATIONS, controller=_controllers.CONTROLLERS,
                       estimator=_estimators.ESTIMATORS, accel=ACCELERATIONS, integrator=_plant.INTEGRATORS,
                       plant=PLANTS)
        for field, allowed in choices.items():
            if getattr(self, field) not in allowed:
                raise ConfigError(f"LoopConfig.{field}", f"{getattr(self, field)!r}; expected one of {allowed}")
        tracking = _estimators.TRACKING_ESTIMATORS
        if (self.controller == "slotine-li") != (self.estimator in tracking):
            raise ConfigError("LoopConfig.estimator", f"{self.estimator!r} with controller = {self.controller!r}; "
                              f"expected the controller 'slotine-li' with an estimator of {tracking}, and only then")
        if self.estimator == "rls-physical" and self.params != "inertial":
            raise ConfigError("LoopConfig.estimator", f"'rls-physical' with params = {self.params!r}; expected params "
                              "'inertial' (it estimates the 20 inertial parameters in log-Cholesky coordinates)")
        if not self.control_dt > 0:
            raise ConfigError("LoopConfig.control_dt", f"{self.control_dt!r}; expected > 0 s")
        for field in ("friction_columns", "hold_compensation"):
            if not isinstance(getattr(self, field), bool):
                raise ConfigError(f"LoopConfig.{field}", f"{getattr(self, field)!r}; expected True or False")
        if self.friction_columns and self.estimator == "slotine-li":
            raise ConfigError("LoopConfig.friction_columns", "True with estimator = 'slotine-li'; expected an "
                              "estimator of regression pairs or 'composite' (the columns enter the torque prediction)")
        for field in ("substeps", "n_steps"):
            if not (isinstance(getattr(self, field), int) and getattr(self, field) >= 1):
                raise ConfigError(f"LoopConfig.{field}", f"{getattr(self, field)!r}; expected an integer >= 1")
        return self

    @property
    def plant_dt(self) -> float:
        return self.control_dt / self.substeps


class EstimatorSettings(NamedTuple):
    """The estimator's hyperparameters (each estimator reads those it has; see jaxleg.ESTIMATORS)."""

    forgetting: jax.Array  # () lambda in (0, 1]
    noise_weight: jax.Array  # () r > 0
    p0: jax.Array  # () initial covariance scale
    max_trace: jax.Array  # () cap on trace(P); inf for none


class SensorSettings(NamedTuple):
    """What the measurement adds: noise on the measured state, the "filtered" mode's low-pass."""

    q_noise: jax.Array  # () rad, std of the position measurement noise
    qd_noise: jax.Array  # () rad/s, std of the velocity measurement noise
    filter_bandwidth: jax.Array  # () rad/s, the "filtered" mode's low-pass a/(s + a)


class ScenarioSettings(NamedTuple):
    """What happens to the leg during the run."""

    payload_mass: jax.Array  # () kg, a point mass grasped at the tip ...
    payload_time: jax.Array  # () s ... from this time on (inf: never)


_FLAT = flat_fields({"estimator": EstimatorSettings, "sensor": SensorSettings, "scenario": ScenarioSettings})


class LoopSettings(NamedTuple):
    """Traced settings of a closed-loop run, grouped by meaning: new values reuse the compiled program."""

    gains: Gains
    estimator: EstimatorSettings
    sensor: SensorSettings
    scenario: ScenarioSettings
    effects: PlantEffects  # damping, friction, armature, torque-sensor bias: the plant's alone
    speed_limit: jax.Array  # () rad/s; a joint faster than this marks the leg diverged

    @classmethod
    def default(cls, dtype=None, **overrides) -> "LoopSettings":
        """No forgetting, r = 1, p0 = 1, no cap, no noise, a = 20 rad/s, no payload, no effects, 50 rad/s.

        overrides as in ``replace``, scalars taken in dtype.
        """
        f = lambda x: jnp.asarray(x, dtype)
        settings = cls(Gains.default(dtype), EstimatorSettings(f(1.0), f(1.0), f(1.0), f(jnp.inf)),
                       SensorSettings(f(0.0), f(0.0), f(20.0)), ScenarioSettings(f(0.0), f(jnp.inf)),
                       PlantEffects.none(dtype), f(50.0))
        return settings.replace(**{k: v if k in cls._fields and k != "speed_limit" else _number(k, v, dtype)
                                   for k, v in overrides.items()})

    def replace(self, **overrides) -> "LoopSettings":
        """These settings with some replaced: whole groups (gains=, estimator=, sensor=, scenario=, effects=,
        speed_limit=) or single fields by their own names (p0=, forgetting=, q_noise=, payload_mass=, ...).
        A Python number takes the dtype of the value it replaces. Concrete values are checked (ConfigError
        naming the field: its dtype, shape and range, see ``_settings_check``)."""
        converted = {k: v if k in self._fields and k != "speed_limit" else _number(k, v, self._field_dtype(k))
                     for k, v in overrides.items()}
        return _settings_check.check_settings(replace_grouped(self, _FLAT, converted))

    def _field_dtype(self, name: str):
        if name == "speed_limit":
            return self.speed_limit.dtype
        return getattr(getattr(self, _FLAT[name]), name).dtype if name in _FLAT else None


def _number(name: str, value, dtype) -> jax.Array:
    """value as an array of dtype, or ConfigError naming the setting (``LoopSettings.estimator.p0``) where it is
    not numbers."""
    if isinstance(value, jax.Array):
        return value
    try:
        if isinstance(value, (str, bytes)) or value is None:
            raise TypeError(type(value).__name__)
        return jnp.asarray(value, dtype)
    except (TypeError, ValueError, OverflowError) as error:
        path = f"{_FLAT[name]}.{name}" if name in _FLAT else name
        raise ConfigError(f"LoopSettings.{path}", f"{value!r}; expected a number ({error})") from None


class Log(NamedTuple):
    """One row per control step k (leading axis K = n_steps)."""

    t: jax.Array  # (K,) s
    q: jax.Array  # (K, 4) rad, true state at t[k]
    qd: jax.Array  # (K, 4) rad/s
    qdd: jax.Array  # (K, 4) rad/s^2, the plant's true acceleration at t[k]
    q_ref: jax.Array  # (K, 4) rad
    tau: jax.Array  # (K, 4) N m, held over [t[k], t[k+1])
    theta_hat: jax.Array  # (K, n [+ FRICTION_COLUMNS]) the estimate tau[k] was computed with
    theta_true: jax.Array  # (K, n [+ FRICTION_COLUMNS]) the plant's parameters in the same parametrisation
    trace_p: jax.Array  # (K,) trace of the estimator's covariance
    pred_error: jax.Array  # (K,) N m, |tau - Y theta_hat| of step k's regression pair, before its update
    rel_error: jax.Array  # (K,) |theta_hat - theta_true| / |theta_true| on the model's identifiable combinations
    physical: jax.Array  # (K,) bool, theta_hat is a physical leg (see jaxleg.is_physical)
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


def mjx_base_model(p_nom: LegParams, config: LoopConfig, impl: str = "jax"):
    """The MJX model template for ``rollout(..., mjx_model=...)``: ``to_mjcf(p_nom)`` at config's plant rate.

    ``impl`` is MJX's implementation: "jax", or "warp" (MuJoCo Warp, float32 only;
    needs the ``warp-lang`` package that mujoco-mjx names).
    """
    return _mjx_plant.base_model(p_nom, config.plant_dt, config.integrator, impl)


class Setup(NamedTuple):
    """What every control step needs from the configuration and the nominal leg, derived once (``make_setup``).

    Pass it where a function takes ``p_nom`` to share it between calls (the Monte
    Carlo and the tuning build it once per run).
    """

    model: Model  # the nominal leg (lengths and gravity taken as known) and the basis pi = basis theta
    truth: Truth  # the identifiable projector and the least-squares fit of a leg
    theta_nom: jax.Array  # (n [+ FRICTION_COLUMNS],) the nominal leg's estimate, friction coefficients 0


def make_setup(config: LoopConfig, p_nom: LegParams) -> Setup:
    """The ``Setup`` of config's parametrisation (and friction columns) on the nominal leg p_nom."""
    model = _controllers.make_model(config.params, p_nom)
    extra = jnp.zeros(FRICTION_COLUMNS if config.friction_columns else 0, p_nom.mass.dtype)
    return Setup(model, _truth.make_truth(model), jnp.concatenate([_controllers.nominal_theta(config.params, p_nom),
                                                                     extra]))


def as_setup(config: LoopConfig, nominal: LegParams | Setup) -> Setup:
    """nominal if it is a ``Setup`` (checked against config's shapes), else ``make_setup(config, nominal)``."""
    if not isinstance(nominal, Setup):
        return make_setup(config, nominal)
    n = _controllers.nominal_theta(config.params, nominal.model.p_nom).shape[0]
    width = n + (FRICTION_COLUMNS if config.friction_columns else 0)
    if nominal.model.basis.shape[-1] != n or nominal.theta_nom.shape[-1] != width:
        raise ValueError(f"setup: theta_nom of {nominal.theta_nom.shape[-1]} parameters and a basis of "
                         f"{nominal.model.basis.shape[-1]}; expected {width} and {n} for params = {config.params!r}, "
                         f"friction_columns = {config.friction_columns} (build it with make_setup(config, p_nom))")
    return nominal


class _Leg(NamedTuple):
    """What a run derives from the plant's leg: its parameters before and after the grasp."""

    theta_before: jax.Array  # (n [+ FRICTION_COLUMNS],) the plant's parameters before the grasp ...
    theta_after: jax.Array  # ... and after it
    scale_before: jax.Array  # () |P theta_before[:n]|, the relative error's denominator before the grasp ...
    scale_after: jax.Array  # ... and after it
    p_payload: LegParams  # the leg holding the payload
    plant_models: tuple  # MJX models before and after the grasp, or ()


def _leg(config: LoopConfig, setup: Setup, p_true: LegParams, settings: LoopSettings, mjx_model=None) -> _Leg:
    """The plant leg's part of a run. With friction columns the plant's damping, Coulomb friction and sensor bias
    follow the inertial part."""
    p_payload = _inertia.attach_payload(p_true, settings.scenario.payload_mass)
    effects = settings.effects
    extra = (jnp.concatenate([effects.damping, effects.friction, effects.sensor_bias]) if config.friction_columns
             else jnp.zeros(0, p_true.mass.dtype))
    full = lambda p: jnp.concatenate([_truth.true_theta(config, setup.model, p, setup.truth),
                                      extra.astype(p_true.mass.dtype)])
    plant_models = ()
    if config.plant == "mjx":
        if mjx_model is None:
            raise ValueError("config.plant = 'mjx' needs mjx_model=jaxleg.mjx_base_model(p_nom, config)")
        plant_models = tuple(_mjx_plant.leg_model(mjx_model, p, effects) for p in (p_true, p_payload))
    before, after = full(p_true), full(p_payload)
    n = setup.model.basis.shape[1]
    scale = lambda theta: _truth.projected_norm(setup.truth.projector, theta[:n])
    return _Leg(before, after, scale(before), scale(after), p_payload, plant_models)


def _estimator(config: LoopConfig, settings: LoopSettings) -> _estimators.Estimator:
    est = settings.estimator
    return _estimators.make_estimator(config.estimator, forgetting=est.forgetting, noise=est.noise_weight, p0=est.p0,
                                      max_trace=est.max_trace)


def _controller(config: LoopConfig, setup: Setup, reference) -> _controllers.Controller:
    inertia = None
    if config.controller == "pd-gravity":  # its gains scaled by the nominal inertia at the reference's start
        q_start = reference(jnp.zeros((), setup.theta_nom.dtype)).q
        inertia = jnp.diagonal(_newton_euler.mass_matrix_ne(setup.model.p_nom, q_start))
    return _controllers.make_controller(config.controller, hold_compensation=config.hold_compensation, inertia=inertia)


class _Laws(NamedTuple):
    """What every leg's step shares: the estimator, the controller, the "filtered" mode's per-period decay."""

    estimator: _estimators.Estimator
    controller: _controllers.Controller
    decay: jax.Array  # () exp(-a control_dt)


def _laws(config: LoopConfig, setup: Setup, reference, settings: LoopSettings) -> _Laws:
    dt = jnp.asarray(config.control_dt, setup.theta_nom.dtype)
    return _Laws(_estimator(config, settings), _controller(config, setup, reference),
                 jnp.exp(-settings.sensor.filter_bandwidth * dt))


def _friction_velocity(config: LoopConfig, settings: LoopSettings):
    """The plant's friction smoothing speed (rad/s) where the regressor has friction columns, else None."""
    return settings.effects.friction_velocity if config.friction_columns else None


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
                                             _measurement.noise_source(key, dtype), 0, ref0.q, ref0.qd)
    filt = _measurement.initial_filter(config.accel, setup.model, _friction_velocity(config, settings), q_meas0,
                                       qd_meas0)
    # The prior covers the identifiable combinations only, so forgetting cannot wind P up elsewhere. The
    # friction columns' coefficients (all identifiable once the joints move both ways) get a prior variance of
    # FRICTION_PRIOR, not p0's vague one: with p0 = 1e6 the first few pairs, in which Coulomb and offset columns
    # are alike, put several N m into each, and computed torque compensating that much diverged.
    n, extra = setup.truth.projector.shape[0], theta0.shape[0] - setup.truth.projector.shape[0]
    prior = jnp.zeros((n + extra, n + extra), dtype).at[:n, :n].set(setup.truth.projector)
    friction_scale = jnp.sqrt(FRICTION_PRIOR / settings.estimator.p0) * jnp.eye(extra, dtype=dtype)
    est0 = _estimator(config, settings).init(theta0, prior.at[n:, n:].set(friction_scale))
    return LoopState(ref0.q, ref0.qd, q_meas0, qd_meas0, est0, filt, jnp.zeros((), bool))


def _step_function(config: LoopConfig, setup: Setup, laws: _Laws, leg: _Leg, p_true: LegParams, reference,
                   settings: LoopSettings, draw, mjx_data=None, unroll: bool = False):
    """One leg's control step ``step(state, k) -> (state, Log row)``: ``rollout_segment``'s scan body.

    draw(k): the standard normal draws of the measurement after step k - 1 (``_measurement.standard_noise``).
    """
    model, effects = setup.model, settings.effects
    dtype = setup.theta_nom.dtype
    dt = jnp.asarray(config.control_dt, dtype)
    estimator, controller = laws.estimator, laws.controller
    velocity = _friction_velocity(config, settings)
    n = model.basis.shape[1]  # the model's parameters; theta_hat's entries past n are the friction columns'

    def plant(grasped) -> _plant.Plant:
        if config.plant == "mjx":
            return _mjx_plant.mjx_plant(_mjx_plant.choose(grasped, *leg.plant_models), mjx_data, config.substeps,
                                        effects)
        p = jax.tree.map(lambda x, y: jnp.where(grasped, y, x), p_true, leg.p_payload)
        return _plant.jax_plant(p, config.plant_dt, config.substeps, config.integrator, effects, unroll)

    def step(carry: LoopState, k):
        t = k.astype(dtype) * dt
        ref = reference(t)
        grasped = t >= settings.scenario.payload_time
        theta_true = jnp.where(grasped, leg.theta_after, leg.theta_before)
        theta_hat = carry.est.theta_hat
        tau = controller.torque(model, theta_hat[:n], settings.gains, carry.q_meas, carry.qd_meas, reference, t, dt)
        if config.friction_columns:  # compensate the estimated viscous and Coulomb friction (not the offset)
            columns = _measurement.friction_columns(velocity, carry.qd_meas, offset=False)
            tau = jnp.clip(tau + _linalg.matmul(columns, theta_hat[n:]), -settings.gains.torque_limit,
                           settings.gains.torque_limit)

        (q1, qd1), qdd_true = plant(grasped).step((carry.q, carry.qd), tau)
        q_meas1, qd_meas1 = _measurement.measure(settings.sensor.q_noise, settings.sensor.qd_noise, draw, k + 1, q1,
                                                 qd1)
        y, tau_reg, filt = _measurement.regression_pair(
            config.accel, model, velocity, (settings.sensor.filter_bandwidth, laws.decay), dt, carry.filt,
            (carry.q_meas, carry.qd_meas), (q_meas1, qd_meas1), qdd_true, tau + effects.sensor_bias)
        measurement = _estimators.Measurement(y, tau_reg)
        if config.controller == "slotine-li":  # its adaptation law reads the tracking signals at the measured state
            qd_r, qdd_r, s = _controllers.slotine_li_signals(settings.gains, carry.q_meas, carry.qd_meas, ref)
            y_sl = _controllers.slotine_li_regressor(model, carry.q_meas, carry.qd_meas, qd_r, qdd_r)
            # the tracking term adapts the rigid-body parameters only; the friction columns learn from the
            # prediction error of the regression pair (composite)
            y_sl = jnp.concatenate([y_sl, jnp.zeros((4, theta_hat.shape[0] - n), dtype)], axis=1)
            measurement = measurement._replace(tracking_regressor=y_sl, sliding=s, dt=dt)
        est = estimator.update(carry.est, measurement)

        finite = jnp.all(jnp.isfinite(q1)) & jnp.all(jnp.isfinite(qd1)) & jnp.all(jnp.isfinite(est.theta_hat))
        diverged = carry.diverged | ~finite | jnp.any(jnp.abs(qd1) > settings.speed_limit)
        keep = lambda new, old: jax.tree.map(lambda n, o: jnp.where(diverged, o, n), new, old)
        new = LoopState(q1, qd1, q_meas1, qd_meas1, est, filt, diverged)
        new = keep(new._replace(diverged=diverged), carry._replace(diverged=diverged))
        row = Log(t=t, q=carry.q, qd=carry.qd, qdd=qdd_true, q_ref=ref.q, tau=tau, theta_hat=theta_hat,
                  theta_true=theta_true, trace_p=estimator.covariance_trace(carry.est),
                  pred_error=jnp.linalg.norm(tau_reg - _linalg.matmul(y, theta_hat)),
                  rel_error=(_truth.projected_norm(setup.truth.projector, theta_hat[:n] - theta_true[:n])
                             / jnp.where(grasped, leg.scale_after, leg.scale_before)),
                  physical=_physical.is_physical(_linalg.matmul(model.basis, theta_hat[:n])), diverged=carry.diverged)
        return new, row

    return step


def _segment(config: LoopConfig, setup: Setup, p_true: LegParams, reference, settings: LoopSettings, key: jax.Array,
             state: LoopState, k0, mjx_model, unroll: bool) -> tuple[LoopState, Log]:
    leg = _leg(config, setup, p_true, settings, mjx_model)
    mjx_data = _mjx_plant.make_data(mjx_model) if config.plant == "mjx" else None
    step = _step_function(config, setup, _laws(config, setup, reference, settings), leg, p_true, reference, settings,
                          _measurement.noise_source(key, setup.theta_nom.dtype), mjx_data, unroll)
    return jax.lax.scan(step, state, k0 + jnp.arange(config.n_steps))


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
    if p_nom.mass.shape != (2,):
        raise ValueError(f"p_nom is a batch of legs (mass of shape {p_nom.mass.shape}); expected one nominal leg "
                         "(the run perturbs it)")
    check_dtypes(p_nom, p_nom, reference, settings)
    _trajectories.check_reference(reference)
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
