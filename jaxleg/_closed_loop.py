"""The adaptive control loop as one jitted ``lax.scan``: reference -> controller -> plant -> estimator.

Time runs in control steps of ``control_dt`` s (100 Hz by default). In step k
the controller sees the measured state at t_k and the reference, its torque is
held (zero-order hold) over [t_k, t_k+1) while the plant takes ``substeps``
integration steps, and then the estimator takes one regression pair.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg import (_controllers, _estimators, _inertia, _linalg, _mjx_plant, _newton_euler, _physical, _plant,
                    _regressors)
from jaxleg._controllers import Gains, Model
from jaxleg._params import LegParams, replace_unchecked
from jaxleg._plant import PlantEffects

ACCELERATIONS = ("true", "difference", "filtered")
PLANTS = ("jax", "mjx")
# LoopConfig.friction_columns: per joint j, b_j qd_j + f_j tanh(qd_j / v) + o_j appended to the regressor, with
# the plant's own smoothing speed v (PlantEffects.friction_velocity); o_j absorbs a torque-sensor bias.
FRICTION_COLUMNS = 12  # b_1..b_4 (N m s/rad), f_1..f_4 (N m), o_1..o_4 (N m)
FRICTION_PRIOR = 1.0  # prior variance of each friction coefficient, (N m s/rad)^2 or (N m)^2, whatever p0 is
_N_FIT_STATES = 32  # random states whose stacked regressor defines identifiability and fitted truths
_FIT_SEED = 20240601


@functools.cache
def _fit_states() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fixed fit states (q, qd, qdd), each (_N_FIT_STATES, 4) float64, in ``random_states``' ranges
    but drawn by NumPy: constants, so no PRNG is compiled into the loop."""
    rng = np.random.default_rng(_FIT_SEED)
    limit = np.array([np.pi, _regressors.Q_Y_MAX, np.pi, np.pi])
    shape = (_N_FIT_STATES, 4)
    return (rng.uniform(-1, 1, shape) * limit, rng.uniform(-_regressors.QD_MAX, _regressors.QD_MAX, shape),
            rng.uniform(-_regressors.QDD_MAX, _regressors.QDD_MAX, shape))


class LoopConfig(NamedTuple):
    """Static choices of a closed-loop run (hashable: a change recompiles)."""

    params: str = "com"  # "com" (the paper's 5) or "inertial" (the 20)
    controller: str = "ctc"  # see jaxleg.CONTROLLERS
    estimator: str = "rls-sqrt"  # see jaxleg.ESTIMATORS
    accel: str = "true"  # "true" plant acceleration, "difference" of velocities, "filtered" regressor
    integrator: str = "rk4"  # "rk4" or "euler" (semi-implicit)
    control_dt: float = 0.01  # s, the zero-order-hold period
    substeps: int = 10  # plant steps per control period (1 kHz by default)
    n_steps: int = 1000  # control steps (10 s by default)
    hold_compensation: bool = True  # "ctc" evaluated at the middle of each hold (see jaxleg.control)
    plant: str = "jax"  # "jax" (forward_dynamics_ne integrated here) or "mjx" (MuJoCo MJX steps)
    unroll: bool = False  # write RK4's four stages out: 1.6x faster on an H100, 2x longer to compile
    friction_columns: bool = False  # estimate viscous, Coulomb and offset torques per joint too (FRICTION_COLUMNS)

    def validate(self) -> "LoopConfig":
        """Raise ValueError naming the first bad field; return self."""
        choices = dict(params=_controllers.PARAMETRISATIONS, controller=_controllers.CONTROLLERS,
                       estimator=_estimators.ESTIMATORS, accel=ACCELERATIONS, integrator=_plant.INTEGRATORS,
                       plant=PLANTS)
        for field, allowed in choices.items():
            if getattr(self, field) not in allowed:
                raise ValueError(f"LoopConfig.{field} = {getattr(self, field)!r}; expected one of {allowed}")
        tracking = _estimators.TRACKING_ESTIMATORS
        if (self.controller == "slotine-li") != (self.estimator in tracking):
            raise ValueError(f"LoopConfig.estimator = {self.estimator!r} with controller = {self.controller!r}; "
                             f"expected the controller 'slotine-li' with an estimator of {tracking}, and only then")
        if self.estimator == "rls-physical" and self.params != "inertial":
            raise ValueError(f"LoopConfig.params = {self.params!r} with estimator = 'rls-physical'; expected "
                             "'inertial' (it estimates the 20 inertial parameters in log-Cholesky coordinates)")
        if not self.control_dt > 0:
            raise ValueError(f"LoopConfig.control_dt = {self.control_dt!r}; expected > 0 s")
        for field in ("unroll", "friction_columns", "hold_compensation"):
            if not isinstance(getattr(self, field), bool):
                raise ValueError(f"LoopConfig.{field} = {getattr(self, field)!r}; expected True or False")
        if self.friction_columns and self.estimator == "slotine-li":
            raise ValueError("LoopConfig.friction_columns = True with estimator = 'slotine-li'; expected an estimator "
                             "of regression pairs or 'composite' (the columns enter the torque prediction)")
        for field in ("substeps", "n_steps"):
            if not (isinstance(getattr(self, field), int) and getattr(self, field) >= 1):
                raise ValueError(f"LoopConfig.{field} = {getattr(self, field)!r}; expected an integer >= 1")
        return self

    @property
    def plant_dt(self) -> float:
        return self.control_dt / self.substeps


class LoopSettings(NamedTuple):
    """Traced settings of a closed-loop run: new values reuse the compiled program."""

    gains: Gains
    forgetting: jax.Array  # () lambda in (0, 1]
    noise_weight: jax.Array  # () r > 0
    p0: jax.Array  # () initial covariance scale
    max_trace: jax.Array  # () cap on trace(P); inf for none
    filter_bandwidth: jax.Array  # () rad/s, the "filtered" mode's low-pass a/(s + a)
    q_noise: jax.Array  # () rad, std of the position measurement noise
    qd_noise: jax.Array  # () rad/s, std of the velocity measurement noise
    payload_mass: jax.Array  # () kg, a point mass grasped at the tip ...
    payload_time: jax.Array  # () s ... from this time on (inf: never)
    speed_limit: jax.Array  # () rad/s; a joint faster than this marks the leg diverged
    effects: PlantEffects  # damping, friction, armature, torque-sensor bias: the plant's alone

    @classmethod
    def default(cls, dtype=None, **overrides) -> "LoopSettings":
        """No forgetting, r = 1, p0 = 1, no cap, a = 20 rad/s, no noise, no payload, 50 rad/s, no effects."""
        f = lambda x: jnp.asarray(x, dtype)
        values = dict(gains=Gains.default(dtype), forgetting=f(1.0), noise_weight=f(1.0), p0=f(1.0),
                      max_trace=f(jnp.inf), filter_bandwidth=f(20.0), q_noise=f(0.0), qd_noise=f(0.0),
                      payload_mass=f(0.0), payload_time=f(jnp.inf), speed_limit=f(50.0),
                      effects=PlantEffects.none(dtype))
        values.update({k: v if k in ("gains", "effects") else f(v) for k, v in overrides.items()})
        return cls(**values)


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


def mjx_base_model(p_nom: LegParams, config: LoopConfig):
    """The MJX model template for ``rollout(..., mjx_model=...)``: ``to_mjcf(p_nom)`` at config's plant rate."""
    return _mjx_plant.base_model(p_nom, config.plant_dt, config.integrator)


def attach_payload(p: LegParams, mass) -> LegParams:
    """The leg with a point mass (kg) rigidly attached at the tip, merged into the lower link."""
    tip = jnp.zeros(3, p.com.dtype).at[2].set(p.lower_length)
    m2, c2, i2 = p.mass[1], p.com[1], p.inertia[1]
    total = m2 + mass
    com = (m2 * c2 + mass * tip) / total
    inertia = i2 + _inertia.parallel_axis(m2, c2 - com) + _inertia.parallel_axis(mass, tip - com)
    return replace_unchecked(p, mass=p.mass.at[1].set(total), com=p.com.at[1].set(com),
                             inertia=p.inertia.at[1].set(inertia))


class _Truth(NamedTuple):
    projector: jax.Array  # (n, n) onto the identifiable combinations of theta
    stacked: jax.Array  # (S, 20) stacked inertial regressor at the fit states
    pinv: jax.Array  # (n, S) pseudo-inverse of the same under the model's parametrisation


def _truth(model: Model) -> _Truth:
    q, qd, qdd = (jnp.asarray(x, model.p_nom.mass.dtype) for x in _fit_states())
    y = jax.vmap(_newton_euler.inertial_regressor_ne, (None, 0, 0, 0))(model.p_nom, q, qd, qdd)
    y = y.reshape(-1, _inertia.N_INERTIAL)
    ym = _linalg.matmul(y, model.basis)
    u, s, vt = jnp.linalg.svd(ym, full_matrices=False)
    keep = s > max(ym.shape) * jnp.finfo(ym.dtype).eps * s[0] * 10.0
    basis = vt * keep[:, None]
    pinv = _linalg.matmul(vt.T * jnp.where(keep, 1.0 / jnp.where(keep, s, 1.0), 0.0), u.T)
    return _Truth(_linalg.matmul(basis.T, basis), y, pinv)


def true_theta(config: LoopConfig, model: Model, p: LegParams, truth: _Truth | None = None) -> jax.Array:
    """The plant p's parameters under the model's parametrisation, (n,).

    "inertial": inertial_parameters(p). "com": the least-squares theta whose
    torques best match p's over fixed random states; exactly
    com_parameters(p) / com_parameters(p_nom) when p differs from the nominal
    leg only in its CoM distances.
    """
    if config.params == "inertial":
        return _inertia.inertial_parameters(p)
    truth = _truth(model) if truth is None else truth
    return _linalg.matmul(truth.pinv, _linalg.matmul(truth.stacked, _inertia.inertial_parameters(p)))


def relative_error(projector, theta_hat, theta_true):
    """|P (theta_hat - theta_true)| / |P theta_true|, P onto the identifiable combinations."""
    project = lambda x: jnp.sum(projector * x[..., None, :], axis=-1)  # elementwise: no matrix product
    return (jnp.linalg.norm(project(theta_hat - theta_true), axis=-1)
            / jnp.linalg.norm(project(theta_true), axis=-1))


class LoopState(NamedTuple):
    """What one control step hands the next: a run can stop and resume between any two steps."""

    q: jax.Array  # (4,) rad, the plant's true state
    qd: jax.Array  # (4,) rad/s
    q_meas: jax.Array  # (4,) rad, as measured
    qd_meas: jax.Array  # (4,) rad/s
    est: _estimators.RLSState
    filt: tuple  # (tau_f, yp_f, yn_f, yp_prev, yn_prev) for accel="filtered", else ()
    diverged: jax.Array  # () bool


def _known_zero(x) -> bool:
    """x is a concrete array of zeros (not a tracer): work it would scale can be skipped, exactly."""
    return not isinstance(x, jax.core.Tracer) and not np.any(np.asarray(x))


def _measure(settings: LoopSettings, key, k, q, qd):
    """The state q, qd as measured after control step k - 1 (noise keyed by key and k)."""
    if _known_zero(settings.q_noise) and _known_zero(settings.qd_noise):
        return q, qd
    kq, kqd = jax.random.split(jax.random.fold_in(key, k))
    return (q + settings.q_noise * jax.random.normal(kq, q.shape, q.dtype),
            qd + settings.qd_noise * jax.random.normal(kqd, qd.shape, qd.dtype))


def _friction_columns(config: LoopConfig, effects: PlantEffects, qd, offset: bool = True):
    """(4, FRICTION_COLUMNS) [diag(qd), diag(tanh(qd / v)), I] (the offset's I zero where offset is False),
    or (4, 0) without friction columns."""
    if not config.friction_columns:
        return jnp.zeros((4, 0), qd.dtype)
    eye = jnp.eye(4, dtype=qd.dtype)
    return jnp.concatenate([_regressors.friction_regressor(qd, effects.friction_velocity),
                            eye if offset else 0.0 * eye], axis=1)


def _with_friction(config: LoopConfig, effects: PlantEffects, y, qd):
    """The regressor y (4, n) with the friction columns at velocity qd appended."""
    return jnp.concatenate([y, _friction_columns(config, effects, qd)], axis=1)


def _filter_regressors(config: LoopConfig, model: Model, effects: PlantEffects, q, qd):
    """Momentum regressor Y_p and momentum-free regressor Y_n, each (4, n [+ FRICTION_COLUMNS]).

    Friction and offset need no acceleration: their columns join Y_n (and zeros Y_p).
    """
    p = model.p_nom
    zero = jnp.zeros(_inertia.N_INERTIAL, q.dtype)
    yp = jax.jacfwd(lambda pi: _newton_euler.momentum_pi(p, pi, q, qd))(zero)
    yn = jax.jacfwd(lambda pi: _newton_euler.momentum_free_torque_pi(p, pi, q, qd))(zero)
    yp, yn = _linalg.matmul(yp, model.basis), _linalg.matmul(yn, model.basis)
    extra = _friction_columns(config, effects, qd)
    return jnp.concatenate([yp, jnp.zeros_like(extra)], axis=1), jnp.concatenate([yn, extra], axis=1)


class _Setup(NamedTuple):
    """What every control step needs, derived from the inputs once per program."""

    model: Model
    truth: _Truth
    estimator: _estimators.Estimator
    theta_before: jax.Array  # (n,) the plant's parameters before the grasp ...
    theta_after: jax.Array  # ... and after it
    p_payload: LegParams
    pd_inertia: jax.Array | None
    plant_models: tuple  # MJX models before and after the grasp, or ()


def _leg_setup(config: LoopConfig, model: Model, truth: _Truth, p_true, settings: LoopSettings) -> dict:
    """The part of ``_setup`` that depends on the plant's leg: its parameters before and after the grasp.

    With friction columns the plant's damping, Coulomb friction and sensor bias follow the inertial part.
    """
    p_payload = attach_payload(p_true, settings.payload_mass)
    effects = settings.effects
    extra = (jnp.concatenate([effects.damping, effects.friction, effects.sensor_bias]) if config.friction_columns
             else jnp.zeros(0, p_true.mass.dtype))
    full = lambda p: jnp.concatenate([true_theta(config, model, p, truth), extra.astype(p_true.mass.dtype)])
    return dict(theta_before=full(p_true), theta_after=full(p_payload), p_payload=p_payload)


def _estimator(config: LoopConfig, settings: LoopSettings) -> _estimators.Estimator:
    return _estimators.make_estimator(config.estimator, forgetting=settings.forgetting, noise=settings.noise_weight,
                                      p0=settings.p0, max_trace=settings.max_trace)


def _setup(config: LoopConfig, p_true, p_nom, reference, settings: LoopSettings, mjx_model) -> _Setup:
    model = _controllers.make_model(config.params, p_nom)
    truth = _truth(model)
    estimator = _estimator(config, settings)
    leg = _leg_setup(config, model, truth, p_true, settings)
    p_payload = leg["p_payload"]
    plant_models = ()
    if config.plant == "mjx":
        if mjx_model is None:
            raise ValueError("config.plant = 'mjx' needs mjx_model=jaxleg.mjx_base_model(p_nom, config)")
        plant_models = tuple(_mjx_plant.leg_model(mjx_model, p, settings.effects) for p in (p_true, p_payload))
    pd_inertia = None
    if config.controller == "pd-gravity":
        q_start = reference(jnp.zeros((), p_nom.mass.dtype)).q
        pd_inertia = jnp.diagonal(_newton_euler.mass_matrix_ne(p_nom, q_start))
    return _Setup(model, truth, estimator, pd_inertia=pd_inertia, plant_models=plant_models, **leg)


def initial_state(config: LoopConfig, p_true: LegParams, p_nom: LegParams, reference, settings: LoopSettings,
                  key: jax.Array, theta_hat0: jax.Array | None = None) -> LoopState:
    """The loop's state at t = 0: the plant at reference(0), the estimate at theta_hat0 (default nominal)."""
    setup = _setup(config._replace(plant="jax"), p_true, p_nom, reference, settings, None)
    return _initial_state(config, setup, p_nom, reference, settings, key, theta_hat0)


def _initial_state(config: LoopConfig, setup: _Setup, p_nom: LegParams, reference, settings: LoopSettings,
                   key: jax.Array, theta_hat0: jax.Array | None) -> LoopState:
    dtype = p_nom.mass.dtype
    extra = FRICTION_COLUMNS if config.friction_columns else 0
    theta0 = (jnp.concatenate([_controllers.nominal_theta(config.params, p_nom), jnp.zeros(extra, dtype)])
              if theta_hat0 is None else theta_hat0)
    ref0 = reference(jnp.zeros((), dtype))
    q_meas0, qd_meas0 = _measure(settings, key, 0, ref0.q, ref0.qd)
    filt = ()
    if config.accel == "filtered":
        yp0, yn0 = _filter_regressors(config, setup.model, settings.effects, q_meas0, qd_meas0)
        filt = (jnp.zeros(4, dtype), yp0, jnp.zeros_like(yn0), yp0, yn0)
    # The prior covers the identifiable combinations only, so forgetting cannot wind P up elsewhere. The
    # friction columns' coefficients (all identifiable once the joints move both ways) get a prior variance of
    # FRICTION_PRIOR, not p0's vague one: with p0 = 1e6 the first few pairs, in which Coulomb and offset columns
    # are alike, put several N m into each, and computed torque compensating that much diverged.
    n = setup.truth.projector.shape[0]
    prior = jnp.zeros((n + extra, n + extra), dtype).at[:n, :n].set(setup.truth.projector)
    friction_scale = jnp.sqrt(FRICTION_PRIOR / settings.p0) * jnp.eye(extra, dtype=dtype)
    est0 = setup.estimator.init(theta0, prior.at[n:, n:].set(friction_scale))
    return LoopState(ref0.q, ref0.qd, q_meas0, qd_meas0, est0, filt, jnp.zeros((), bool))


def _step_function(config: LoopConfig, p_true: LegParams, p_nom: LegParams, reference, settings: LoopSettings,
                   key: jax.Array, setup: _Setup, mjx_data=None):
    """One leg's control step ``step(state, k) -> (state, Log row)``: ``rollout_segment``'s scan body."""
    dtype = p_nom.mass.dtype
    dt, a = jnp.asarray(config.control_dt, dtype), settings.filter_bandwidth
    model, truth, estimator, effects = setup.model, setup.truth, setup.estimator, settings.effects
    beta = jnp.exp(-a * dt)
    n = model.basis.shape[1]  # the model's parameters; theta_hat's entries past n are the friction columns'

    def step(carry: LoopState, k):
        t = k.astype(dtype) * dt
        ref = reference(t)
        grasped = t >= settings.payload_time
        p_plant = jax.tree.map(lambda x, y: jnp.where(grasped, y, x), p_true, setup.p_payload)
        theta_true = jnp.where(grasped, setup.theta_after, setup.theta_before)
        theta_hat = carry.est.theta_hat
        ref_mid = reference(t + 0.5 * dt) if config.hold_compensation else None
        tau = _controllers.control(config.controller, model, theta_hat[:n], settings.gains, carry.q_meas,
                                   carry.qd_meas, ref, setup.pd_inertia, ref_mid, dt)
        if config.friction_columns:  # compensate the estimated viscous and Coulomb friction (not the offset)
            friction = _linalg.matmul(_friction_columns(config, effects, carry.qd_meas, offset=False), theta_hat[n:])
            tau = jnp.clip(tau + friction, -settings.gains.torque_limit, settings.gains.torque_limit)

        if config.plant == "mjx":
            plant_model = _mjx_plant.choose(grasped, *setup.plant_models)
            q1, qd1, qdd_true = _mjx_plant.plant_steps(plant_model, mjx_data, carry.q, carry.qd, tau,
                                                       config.substeps, effects)
        else:
            def substep(state, _):
                q, qd, qdd = _plant.plant_step(p_plant, state[0], state[1], tau, config.plant_dt,
                                               config.integrator, effects, config.unroll)
                return (q, qd), qdd
            (q1, qd1), qdds = jax.lax.scan(substep, (carry.q, carry.qd), None, length=config.substeps)
            qdd_true = qdds[0]  # the plant's acceleration at t_k
        q_meas1, qd_meas1 = _measure(settings, key, k + 1, q1, qd1)
        tau_meas = tau + effects.sensor_bias

        filt = carry.filt
        if config.accel == "true":
            y = _with_friction(config, effects, _controllers.regressor(model, carry.q_meas, carry.qd_meas, qdd_true),
                               carry.qd_meas)
            tau_reg = tau_meas
        elif config.accel == "difference":
            mid_q, mid_qd = 0.5 * (carry.q_meas + q_meas1), 0.5 * (carry.qd_meas + qd_meas1)
            y = _with_friction(config, effects,
                               _controllers.regressor(model, mid_q, mid_qd, (qd_meas1 - carry.qd_meas) / dt), mid_qd)
            tau_reg = tau_meas
        else:
            tau_f, yp_f, yn_f, yp_prev, yn_prev = filt
            yp, yn = _filter_regressors(config, model, effects, q_meas1, qd_meas1)
            tau_f = beta * tau_f + (1.0 - beta) * tau_meas
            yp_f = beta * yp_f + (1.0 - beta) * 0.5 * (yp_prev + yp)
            yn_f = beta * yn_f + (1.0 - beta) * 0.5 * (yn_prev + yn)
            y, tau_reg = a * (yp - yp_f) + yn_f, tau_f
            filt = (tau_f, yp_f, yn_f, yp, yn)
        pred_error = jnp.linalg.norm(tau_reg - _linalg.matmul(y, theta_hat))
        if config.controller == "slotine-li":  # its adaptation law: the measured state (and the pair, if composite)
            qd_r, qdd_r, s = _controllers.slotine_li_signals(settings.gains, carry.q_meas, carry.qd_meas, ref)
            y_sl = _controllers.slotine_li_regressor(model, carry.q_meas, carry.qd_meas, qd_r, qdd_r)
            # the tracking term adapts the rigid-body parameters only; the friction columns learn from the
            # prediction error of the regression pair (composite)
            y_sl = jnp.concatenate([y_sl, jnp.zeros_like(_friction_columns(config, effects, carry.qd_meas))], axis=1)
            if config.estimator == "composite":
                est = estimator.update(carry.est, jnp.concatenate([y, y_sl]), jnp.concatenate([tau_reg, dt * s]))
            else:
                est = estimator.update(carry.est, y_sl, dt * s)
        else:
            est = estimator.update(carry.est, y, tau_reg)

        finite = jnp.all(jnp.isfinite(q1)) & jnp.all(jnp.isfinite(qd1)) & jnp.all(jnp.isfinite(est.theta_hat))
        diverged = carry.diverged | ~finite | jnp.any(jnp.abs(qd1) > settings.speed_limit)
        keep = lambda new, old: jax.tree.map(lambda n, o: jnp.where(diverged, o, n), new, old)
        new = LoopState(q1, qd1, q_meas1, qd_meas1, est, filt, diverged)
        new = keep(new._replace(diverged=diverged), carry._replace(diverged=diverged))
        row = Log(t=t, q=carry.q, qd=carry.qd, qdd=qdd_true, q_ref=ref.q, tau=tau, theta_hat=theta_hat,
                  theta_true=theta_true, trace_p=jnp.trace(estimator.covariance(carry.est)),
                  pred_error=pred_error, rel_error=relative_error(truth.projector, theta_hat[:n], theta_true[:n]),
                  physical=_physical.is_physical(_linalg.matmul(model.basis, theta_hat[:n])), diverged=carry.diverged)
        return new, row

    return step


@functools.partial(jax.jit, static_argnames="config")
def rollout_segment(config: LoopConfig, p_true: LegParams, p_nom: LegParams, reference, settings: LoopSettings,
                    key: jax.Array, state: LoopState, k0, mjx_model=None) -> tuple[LoopState, Log]:
    """``config.n_steps`` control steps from ``state`` at step k0 (t = k0 control_dt); returns (state, Log).

    Segments chain exactly: ``rollout`` is ``initial_state`` followed by one
    segment, and splitting it into several gives the same numbers (the noise is
    keyed by the global step index). Arguments as in ``rollout``.
    """
    setup = _setup(config, p_true, p_nom, reference, settings, mjx_model)
    return _segment(config, setup, p_true, p_nom, reference, settings, key, state, k0, mjx_model)


def _segment(config: LoopConfig, setup: _Setup, p_true: LegParams, p_nom: LegParams, reference,
             settings: LoopSettings, key: jax.Array, state: LoopState, k0, mjx_model) -> tuple[LoopState, Log]:
    mjx_data = None
    if config.plant == "mjx":
        from mujoco import mjx
        mjx_data = mjx.make_data(mjx_model)
    step = _step_function(config, p_true, p_nom, reference, settings, key, setup, mjx_data)
    return jax.lax.scan(step, state, k0 + jnp.arange(config.n_steps))


@functools.partial(jax.jit, static_argnames="config")
def rollout(config: LoopConfig, p_true: LegParams, p_nom: LegParams, reference, settings: LoopSettings,
            key: jax.Array, theta_hat0: jax.Array | None = None, mjx_model=None) -> Log:
    """Run the adaptive closed loop once; returns its Log.

    Args:
      config: static choices (``LoopConfig``); validate it first.
      p_true: the plant's leg (differs from p_nom in its inertial parameters).
      p_nom: the controller's nominal leg: lengths and gravity are taken as
        known, and the parameters start from it unless theta_hat0 is given.
      reference: a trajectory (``Quintic``, ``MultiSine`` or any pytree with
        ``__call__(t) -> Reference``); the plant starts at reference(0).
      settings: traced settings (``LoopSettings``): gains, estimator, noise,
        payload, plant-only effects.
      key: PRNG key for the measurement noise.
      theta_hat0: (n,) initial estimate; default the nominal leg's.
      mjx_model: for ``config.plant == "mjx"``, the template from
        ``mjx_base_model(p_nom, config)``; each leg's inertials are written into it.

    Everything runs in one ``lax.scan``; vmap over p_true, theta_hat0 or
    settings for batches. A leg whose state turns non-finite or faster than
    settings.speed_limit is frozen and flagged in ``Log.diverged``. For runs in
    pieces, see ``initial_state`` and ``rollout_segment``.
    """
    setup = _setup(config, p_true, p_nom, reference, settings, mjx_model)
    state = _initial_state(config, setup, p_nom, reference, settings, key, theta_hat0)
    return _segment(config, setup, p_true, p_nom, reference, settings, key, state, 0, mjx_model)[1]
