"""The adaptive closed loop: identification, tracking, grasping, batching, no retracing."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxleg
from helpers import random_leg

P_NOM = jaxleg.LegParams.default()
P_TRUE = P_NOM.replace(com=P_NOM.com.at[:, 2].multiply(1.2))  # CoM distances 20% off
REF = jaxleg.default_multisine()
KEY = jax.random.key(0)


def _tracking_rms(log, last_s=2.0, dt=0.01):
    n = int(round(last_s / dt))
    return float(np.sqrt(np.mean((np.asarray(log.q) - np.asarray(log.q_ref))[-n:] ** 2)))


@pytest.mark.parametrize("params", jaxleg.PARAMETRISATIONS)
@pytest.mark.parametrize("estimator", jaxleg.RLS_ESTIMATORS)
def test_rls_identifies_com_error_to_1e6_within_10s(params, estimator):
    config = jaxleg.LoopConfig(params=params, estimator=estimator).validate()
    log = jaxleg.rollout(config, P_TRUE, P_NOM, REF, jaxleg.LoopSettings.default(p0=1e8), KEY)
    assert float(log.rel_error[0]) > 0.05  # it starts visibly wrong
    assert float(log.rel_error[-1]) <= 1e-6
    assert not bool(log.diverged[-1])


def test_true_theta_of_the_com_parametrisation_is_the_papers_ratio():
    model = jaxleg.make_model("com", P_NOM)
    theta = jax.jit(jaxleg.true_theta, static_argnums=0)(jaxleg.LoopConfig(), model, P_TRUE)
    np.testing.assert_allclose(theta, jaxleg.com_parameters(P_TRUE) / jaxleg.com_parameters(P_NOM), rtol=1e-9)


def test_computed_torque_tracks_and_adaptation_beats_fixed_wrong_parameters():
    config = jaxleg.LoopConfig()
    fixed = jaxleg.LoopSettings.default(p0=0.0)  # P = 0: the estimate never moves
    exact = _tracking_rms(jaxleg.rollout(config, P_NOM, P_NOM, REF, fixed, KEY))
    wrong = _tracking_rms(jaxleg.rollout(config, P_TRUE, P_NOM, REF, fixed, KEY))
    adaptive = _tracking_rms(jaxleg.rollout(config, P_TRUE, P_NOM, REF, jaxleg.LoopSettings.default(p0=1e4), KEY))
    assert exact < 2e-3  # rad: the 100 Hz hold is all that is left
    assert adaptive * 5 <= wrong, (exact, wrong, adaptive)


def test_grasped_payload_is_relearned_with_forgetting_only():
    config = jaxleg.LoopConfig(params="inertial", n_steps=1500)
    common = dict(p0=1e4, payload_mass=1.0, payload_time=5.0)
    forget = jaxleg.rollout(config, P_TRUE, P_NOM, REF, jaxleg.LoopSettings.default(forgetting=0.98, **common), KEY)
    keep = jaxleg.rollout(config, P_TRUE, P_NOM, REF, jaxleg.LoopSettings.default(**common), KEY)
    before = int(4.99 / 0.01)
    np.testing.assert_allclose(forget.theta_true[-1], jaxleg.inertial_parameters(
        jaxleg.attach_payload(P_TRUE, 1.0)))
    assert float(forget.rel_error[before]) < 1e-6 and float(keep.rel_error[before]) < 1e-6
    assert float(forget.rel_error[before + 2]) > 0.1  # the grasp makes the estimate wrong
    assert float(forget.rel_error[-1]) < 1e-6  # ...and forgetting relearns the new leg
    assert float(keep.rel_error[-1]) > 1e-2  # without forgetting the old data hold it back
    # the logged error is relative_error of the logged estimate and truth, its denominator switching at the grasp
    projector = jaxleg.make_setup(config, P_NOM).truth.projector
    np.testing.assert_allclose(forget.rel_error, jaxleg.relative_error(projector, forget.theta_hat,
                                                                       forget.theta_true), rtol=1e-9, atol=1e-15)


def test_attach_payload_adds_a_point_mass_at_the_tip():
    p = random_leg(3)
    pi = jaxleg.inertial_parameters(jaxleg.attach_payload(p, 0.7))
    length = float(p.lower_length)
    point = 0.7 * np.array([1, 0, 0, length, length**2, 0, length**2, 0, 0, 0])  # about the knee
    np.testing.assert_allclose(pi[10:], jaxleg.inertial_parameters(p)[10:] + point, atol=1e-12)
    np.testing.assert_allclose(pi[:10], jaxleg.inertial_parameters(p)[:10])


# Both acceleration-free modes are biased by the 100 Hz sampling (README): they must cut the
# initial error at least fivefold, not reach the ideal mode's 1e-6.
@pytest.mark.parametrize("accel", ["difference", "filtered"])
def test_acceleration_free_modes_converge_near_the_truth(accel, tol=0.2):
    config = jaxleg.LoopConfig(accel=accel)
    log = jaxleg.rollout(config, P_TRUE, P_NOM, REF, jaxleg.LoopSettings.default(p0=1e4), KEY)
    assert float(log.rel_error[-1]) < tol * float(log.rel_error[0])


def test_vmaps_over_legs_and_initial_estimates_and_does_not_retrace():
    config = jaxleg.LoopConfig(n_steps=50)
    settings = jaxleg.LoopSettings.default(p0=1e4)
    legs = [P_TRUE, P_NOM.replace(com=P_NOM.com.at[:, 2].multiply(0.9))]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *legs)
    theta0 = jnp.stack([jnp.ones(5), jnp.full(5, 1.1)])
    before = jaxleg.rollout._cache_size()
    logs = jax.vmap(lambda p, th: jaxleg.rollout(config, p, P_NOM, REF, settings, KEY, th))(batch, theta0)
    singles = [jaxleg.rollout(config, legs[i], P_NOM, REF, settings, KEY, theta0[i]) for i in range(2)]
    for i in range(2):
        np.testing.assert_allclose(logs.theta_hat[i], singles[i].theta_hat, rtol=1e-10)
    after_first = jaxleg.rollout._cache_size()
    # new values, same shapes: no new compilation
    jaxleg.rollout(config, legs[1], P_NOM, REF, settings.replace(forgetting=jnp.asarray(0.99)), KEY, theta0[0])
    jaxleg.rollout(config, legs[0], P_NOM.replace(upper_length=0.45), REF, settings, jax.random.key(3), theta0[1])
    assert jaxleg.rollout._cache_size() == after_first <= before + 2


def test_measurement_noise_is_seeded():
    config = jaxleg.LoopConfig(n_steps=100)
    settings = jaxleg.LoopSettings.default(p0=1e4, q_noise=1e-3, qd_noise=1e-2)
    a = jaxleg.rollout(config, P_TRUE, P_NOM, REF, settings, jax.random.key(1))
    b = jaxleg.rollout(config, P_TRUE, P_NOM, REF, settings, jax.random.key(1))
    c = jaxleg.rollout(config, P_TRUE, P_NOM, REF, settings, jax.random.key(2))
    np.testing.assert_array_equal(a.tau, b.tau)
    assert np.abs(np.asarray(a.tau) - np.asarray(c.tau)).max() > 0


@pytest.mark.slow  # 40 s; an execution option (the GPU's), whose programs the CPU never runs by default
def test_unrolled_rk4_stages_give_the_looped_numbers():
    config = jaxleg.LoopConfig(n_steps=20, substeps=3)
    settings = jaxleg.LoopSettings.default(p0=1e4)
    looped = jaxleg.rollout(config, P_TRUE, P_NOM, REF, settings, KEY)
    unrolled = jaxleg.rollout(config, P_TRUE, P_NOM, REF, settings, KEY, unroll=True)
    for field in ("q", "qd", "qdd", "theta_hat"):
        np.testing.assert_allclose(getattr(unrolled, field), getattr(looped, field), rtol=1e-12, atol=1e-14)


def test_divergent_leg_is_flagged_and_frozen():
    config = jaxleg.LoopConfig(controller="ctc-paper", n_steps=300)
    log = jaxleg.rollout(config, P_TRUE, P_NOM, REF, jaxleg.LoopSettings.default(p0=1e4), KEY)
    assert bool(log.diverged[-1])
    assert np.all(np.isfinite(np.asarray(log.q))) and np.all(np.isfinite(np.asarray(log.theta_hat)))
    first = int(np.argmax(np.asarray(log.diverged)))
    np.testing.assert_array_equal(log.q[first:], np.broadcast_to(log.q[first], log.q[first:].shape))


@pytest.mark.parametrize("field, value", [("params", "cm"), ("controller", "lqr"), ("estimator", "kf"),
                                          ("accel", "measured"), ("integrator", "midpoint"),
                                          ("control_dt", 0.0), ("substeps", 0), ("n_steps", 1.5),
                                          ("friction_columns", 1)])
def test_loop_config_rejects_bad_fields(field, value):
    with pytest.raises(ValueError, match=f"LoopConfig.{field}"):
        jaxleg.LoopConfig(**{field: value}).validate()


def test_float32_closed_loop_stays_finite_and_identifies():
    p_nom = jax.tree.map(lambda x: x.astype(jnp.float32), P_NOM)
    p_true = jax.tree.map(lambda x: x.astype(jnp.float32), P_TRUE)
    ref = jaxleg.default_multisine(dtype=jnp.float32)
    log = jaxleg.rollout(jaxleg.LoopConfig(), p_true, p_nom, ref,
                         jaxleg.LoopSettings.default(jnp.float32, p0=1e4), KEY)
    assert log.theta_hat.dtype == jnp.float32
    assert np.all(np.isfinite(np.asarray(log.theta_hat))) and not bool(log.diverged[-1])
    assert float(log.rel_error[-1]) < 1e-3


@pytest.mark.parametrize("accel", [pytest.param("true", marks=pytest.mark.slow), "filtered"])  # filtered also
def test_segments_chain_into_the_whole_rollout(accel):  # carries its filter state across the cuts
    config = jaxleg.LoopConfig(n_steps=120, accel=accel)
    p_true = P_NOM.replace(com=P_NOM.com.at[:, 2].multiply(1.2))
    settings = jaxleg.LoopSettings.default(p0=1e4, q_noise=1e-4, qd_noise=1e-3, payload_mass=0.5, payload_time=0.7)
    ref, key = jaxleg.default_multisine(), jax.random.key(3)
    whole = jaxleg.rollout(config, p_true, P_NOM, ref, settings, key)
    state = jaxleg.initial_state(config, p_true, P_NOM, ref, settings, key)
    pieces = []
    for k0, n in ((0, 40), (40, 40), (80, 40)):  # one segment program, started at three steps
        state, log = jaxleg.rollout_segment(config._replace(n_steps=n), p_true, P_NOM, ref, settings, key, state, k0)
        pieces.append(log)
    # Equal to rounding: the pieces are other XLA programs, and RLS (p0 = 1e4) amplifies last bits.
    for field in ("q", "theta_hat", "rel_error", "trace_p"):
        joined = np.concatenate([getattr(log, field) for log in pieces])
        np.testing.assert_allclose(joined, getattr(whole, field), rtol=1e-8, atol=1e-12, err_msg=field)



def test_a_kept_segment_is_the_rollout_segments_rows_and_last_row():
    """segment_kept (what the Monte Carlo scans) keeps keep(row) of each step of rollout_segment's Log, and its
    last row and state whole."""
    from jaxleg import _closed_loop, _step
    config = jaxleg.LoopConfig(n_steps=30)
    p_true = P_NOM.replace(com=P_NOM.com.at[:, 2].multiply(1.2))
    settings = jaxleg.LoopSettings.default(p0=1e4, q_noise=1e-4)
    ref, key = jaxleg.default_multisine(), jax.random.key(5)
    state = jaxleg.initial_state(config, p_true, P_NOM, ref, settings, key)
    want_state, log = jaxleg.rollout_segment(config, p_true, P_NOM, ref, settings, key, state, 7)
    setup = _step.make_setup(config, P_NOM)
    keep = lambda row: (row.rel_error, jnp.sum(row.q ** 2))  # noqa: E731
    got_state, (rel, q_sq), last = jax.jit(lambda st: _closed_loop.segment_kept(config, p_true, setup, ref, settings,
                                                                               key, st, 7, keep))(state)
    np.testing.assert_allclose(rel, log.rel_error, rtol=1e-10)
    np.testing.assert_allclose(q_sq, np.sum(np.asarray(log.q) ** 2, axis=1), rtol=1e-10)
    for field in _step.Log._fields:
        np.testing.assert_allclose(getattr(last, field), getattr(log, field)[-1], rtol=1e-10, err_msg=field)
    for got, want in zip(jax.tree.leaves(got_state), jax.tree.leaves(want_state)):
        np.testing.assert_allclose(got, want, rtol=1e-10)

def test_sensor_bias_biases_the_estimate_but_not_the_motion():
    config = jaxleg.LoopConfig(n_steps=300)
    p_true = P_NOM.replace(com=P_NOM.com.at[:, 2].multiply(1.2))
    ref, key = jaxleg.default_multisine(), jax.random.key(0)
    clean = jaxleg.LoopSettings.default(p0=1e6)
    biased = clean._replace(effects=jaxleg.PlantEffects.none(sensor_bias=0.5))
    a = jaxleg.rollout(config, p_true, P_NOM, ref, clean, key)
    b = jaxleg.rollout(config, p_true, P_NOM, ref, biased, key)
    assert a.rel_error[-1] < 1e-4 and b.rel_error[-1] > 1e-2
    np.testing.assert_allclose(b.q[:2], a.q[:2])  # row 1: after the first hold, under the same torque


def test_a_setup_built_once_gives_the_same_run_and_a_mismatched_one_is_refused():
    config = jaxleg.LoopConfig(n_steps=100).validate()
    settings = jaxleg.LoopSettings.default(p0=1e4)
    setup = jaxleg.make_setup(config, P_NOM)
    shared = jaxleg.rollout(config, P_TRUE, setup, REF, settings, KEY)
    built = jaxleg.rollout(config, P_TRUE, P_NOM, REF, settings, KEY)
    np.testing.assert_allclose(shared.theta_hat, built.theta_hat, rtol=1e-12)
    np.testing.assert_allclose(shared.rel_error, built.rel_error, rtol=1e-9, atol=1e-15)
    assert setup.theta_nom.shape == (5,) and setup.truth.projector.shape == (5, 5)
    np.testing.assert_allclose(setup.truth.projector @ setup.truth.projector, setup.truth.projector, atol=1e-12)
    with pytest.raises(ValueError, match="setup: theta_nom of 5 parameters.*expected 20 and 20 for params = 'inertial'"):
        jaxleg.rollout(config._replace(params="inertial"), P_TRUE, setup, REF, settings, KEY)


def test_controllers_are_factories_and_ctc_without_compensation_is_the_lagrangian_law():
    """Computed torque and PD + gravity (on the mass matrix, and on given inertias) against the Lagrangian's
    inverse dynamics."""
    q, qd = jnp.array([0.1, -0.3, 0.2, 0.5]), jnp.array([0.4, 0.1, -0.2, 0.3])
    model, gains, t = jaxleg.make_model("com", P_NOM), jaxleg.Gains.default(), 0.37
    theta = jaxleg.nominal_theta("com", P_NOM)
    ref = REF(t)
    v = ref.qdd + gains.kd * (ref.qd - qd) + gains.kp * (ref.q - q)
    tau = jaxleg.ctc(hold_compensation=False).torque(model, theta, gains, q, qd, REF, t, 0.01)
    np.testing.assert_allclose(tau, jaxleg.inverse_dynamics(P_NOM, q, qd, v), rtol=1e-10)  # the Lagrangian's M, C, G
    held = jaxleg.make_controller("ctc").torque(model, theta, gains, q, qd, REF, t, 0.01)
    assert float(jnp.max(jnp.abs(held - tau))) > 1e-3  # the mid-hold evaluation differs
    limited = gains._replace(torque_limit=jnp.full(4, 0.5))
    assert float(jnp.max(jnp.abs(jaxleg.ctc().torque(model, theta, limited, q, qd, REF, t, 0.01)))) <= 0.5
    uneven = gains._replace(kp=jnp.array([100.0, 40.0, 70.0, 20.0]), kd=jnp.array([20.0, 9.0, 15.0, 6.0]))
    gravity = jaxleg.inverse_dynamics(P_NOM, q, 0 * qd, 0 * qd)  # the Lagrangian's G, and M x below
    inertia = lambda x: jaxleg.inverse_dynamics(P_NOM, q, 0 * qd, x) - gravity  # noqa: E731
    p, d = jnp.sqrt(uneven.kp), jnp.sqrt(uneven.kd)
    pd = jaxleg.make_controller("pd-gravity").torque(model, theta, uneven, q, qd, REF, t, 0.01)
    np.testing.assert_allclose(pd, p * inertia(p * (ref.q - q)) + d * inertia(d * (ref.qd - qd)) + gravity,
                               rtol=1e-10)
    diagonal = jnp.array([0.3, 0.2, 0.1, 0.05])
    pd = jaxleg.make_controller("pd-gravity", inertia=diagonal).torque(model, theta, uneven, q, qd, REF, t, 0.01)
    np.testing.assert_allclose(pd, diagonal * (uneven.kp * (ref.q - q) + uneven.kd * (ref.qd - qd)) + gravity,
                               rtol=1e-10)
    with pytest.raises(ValueError, match="controller = 'pid'"):
        jaxleg.make_controller("pid")


def test_config_errors_carry_their_field():
    with pytest.raises(jaxleg.ConfigError, match="LoopConfig.estimator = 'ekf'") as error:
        jaxleg.LoopConfig(estimator="ekf").validate()
    assert error.value.field == "LoopConfig.estimator" and isinstance(error.value, ValueError)
    with pytest.raises(jaxleg.ConfigError) as error:
        jaxleg.LoopConfig(estimator="rls-physical").validate()
    assert error.value.field == "LoopConfig.estimator"


def test_settings_are_grouped_and_replace_routes_single_fields():
    settings = jaxleg.LoopSettings.default(p0=1e4, q_noise=1e-4, payload_mass=0.5)
    assert float(settings.estimator.p0) == 1e4 and float(settings.sensor.q_noise) == 1e-4
    assert float(settings.scenario.payload_mass) == 0.5 and float(settings.estimator.forgetting) == 1.0
    changed = settings.replace(forgetting=0.99, speed_limit=10.0, gains=settings.gains._replace(kp=jnp.ones(4)))
    assert float(changed.estimator.forgetting) == 0.99 and float(changed.estimator.p0) == 1e4
    assert changed.estimator.forgetting.dtype == settings.estimator.forgetting.dtype
    assert float(changed.speed_limit) == 10.0 and float(changed.gains.kp[0]) == 1.0
    with pytest.raises(ValueError, match="LoopSettings.p_zero: no such setting"):
        settings.replace(p_zero=1.0)


def _pd_gravity_run(p_nom, p_true, ref, settings, config, inertia):
    """rollout with the loop's pd-gravity replaced by pd_gravity(inertia) (None: the loop's own law)."""
    from jaxleg import _controllers
    own = _controllers._LOOP_FACTORIES["pd-gravity"]
    _controllers._LOOP_FACTORIES["pd-gravity"] = lambda model, reference, hold: jaxleg.pd_gravity(inertia)
    jax.clear_caches()  # rollout's traces of the loop's own law
    try:
        return jaxleg.rollout(config, p_true, p_nom, ref, settings, KEY)
    finally:
        _controllers._LOOP_FACTORIES["pd-gravity"] = own
        jax.clear_caches()


def test_pd_gravity_on_the_mass_matrix_holds_where_gains_on_its_diagonal_diverge():
    """PD + gravity's default gains, P M_nom(q) P and D M_nom(q) D, against constant gains on M's diagonal at the
    reference's start, nothing else changed: the leg in the realistic scenario (noise, friction, bias, a plant
    20 % off in its CoM and inertias, 10 % in its masses), 10 s. The diagonal diverges; the default tracks."""
    realistic = jaxleg.scenarios.scenario("realistic")
    effects = jaxleg.PlantEffects.none(jnp.float64, 4, damping=realistic.damping, friction=realistic.friction,
                                       sensor_bias=realistic.sensor_bias)
    settings = jaxleg.LoopSettings.default(q_noise=realistic.q_noise, qd_noise=realistic.qd_noise, effects=effects)
    config = jaxleg.LoopConfig(controller="pd-gravity", accel=realistic.accel).validate()
    p_true = P_TRUE.replace(mass=P_NOM.mass * (1 + realistic.mass_spread),
                            inertia=P_NOM.inertia * (1 + realistic.inertia_spread))
    diagonal = jnp.diagonal(jaxleg.mass_matrix_ne(P_NOM, REF(0.0).q))
    runs = {name: _pd_gravity_run(P_NOM, p_true, REF, settings, config, inertia)
            for name, inertia in (("default", None), ("diagonal", diagonal))}
    assert bool(runs["diagonal"].diverged[-1])
    tracking = _tracking_rms(runs["default"])
    assert not bool(runs["default"].diverged[-1]) and tracking < 0.2, tracking
