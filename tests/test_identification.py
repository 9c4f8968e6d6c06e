"""Offline least squares: exact on noiseless runs, friction columns, weighting."""

import jax
import numpy as np
import pytest

import jaxleg

P_NOM = jaxleg.LegParams.default()
P_TRUE = P_NOM.replace(com=P_NOM.com.at[:, 2].multiply(1.2))
REF = jaxleg.default_multisine()
CONFIG = jaxleg.LoopConfig(n_steps=200)
FRICTION = jaxleg.PlantEffects.none(damping=[0.3, 0.5, 0.2, 0.4], friction=[0.8, 0.5, 0.6, 0.3],
                                    friction_velocity=0.05)


def _rel(fit, theta):
    return float(np.linalg.norm(fit.projector @ (fit.theta - theta)) / np.linalg.norm(fit.projector @ theta))


@pytest.mark.parametrize("params", jaxleg.PARAMETRISATIONS)
def test_offline_least_squares_recovers_the_identifiable_parameters_exactly(params):
    config = CONFIG._replace(params=params)
    log = jaxleg.rollout(config, P_TRUE, P_NOM, REF, jaxleg.LoopSettings.default(p0=1e4), jax.random.key(0))
    fit = jaxleg.identification.least_squares(jaxleg.make_model(params, P_NOM), log.q, log.qd, log.qdd, log.tau)
    assert int(fit.rank) == {"com": 5, "inertial": 16, "base": 16}[params]  # the identifiability analysis' rank
    assert _rel(fit, log.theta_true[-1]) < 1e-9
    assert np.all(np.asarray(fit.residual_std) < 1e-9)
    # the online estimate on the same data is close but not exact after 2 s; offline is exact
    assert _rel(fit, log.theta_true[-1]) < float(log.rel_error[-1])


@pytest.mark.parametrize("plant", [pytest.param(p, marks=pytest.mark.slow) if p == "mjx" else p for p in jaxleg.PLANTS])
def test_friction_is_identified_on_a_plant_with_friction(plant):
    config = CONFIG._replace(plant=plant, n_steps=150)
    base = jaxleg.mjx_base_model(P_NOM, config) if plant == "mjx" else None
    settings = jaxleg.LoopSettings.default(p0=1e4, effects=FRICTION)
    log = jaxleg.rollout(config, P_TRUE, P_NOM, REF, settings, jax.random.key(0), mjx_model=base)
    model = jaxleg.make_model("com", P_NOM)
    fit = jaxleg.identification.least_squares(model, log.q, log.qd, log.qdd, log.tau, friction_velocity=0.05)
    truth = np.concatenate([FRICTION.damping, FRICTION.friction])
    np.testing.assert_allclose(fit.friction, truth, rtol=1e-7)
    assert _rel(fit, log.theta_true[-1]) < 1e-7
    without = jaxleg.identification.least_squares(model, log.q, log.qd, log.qdd, log.tau)
    assert _rel(without, log.theta_true[-1]) > 1e-2  # unmodelled friction biases the fit


def test_weighting_discounts_a_noisy_joint():
    log = jaxleg.rollout(CONFIG, P_TRUE, P_NOM, REF, jaxleg.LoopSettings.default(p0=1e4), jax.random.key(0))
    noise = np.random.default_rng(0).normal(size=log.tau.shape) * np.array([1e-3, 1e-3, 1.0, 1e-3])
    model = jaxleg.make_model("com", P_NOM)
    args = (model, log.q, log.qd, log.qdd, np.asarray(log.tau) + noise)
    weighted = jaxleg.identification.least_squares(*args)
    plain = jaxleg.identification.least_squares(*args, weighted=False)
    np.testing.assert_allclose(weighted.residual_std, [1e-3, 1e-3, 1.0, 1e-3], rtol=0.2)
    assert _rel(weighted, log.theta_true[-1]) < 0.2 * _rel(plain, log.theta_true[-1])


@pytest.mark.slow  # 90 s; notebook 04 asserts the same of its own run
def test_trajectory_fit_through_the_simulation_finds_a_physical_leg_that_reproduces_the_run():
    config = CONFIG._replace(params="inertial", estimator="rls-physical", n_steps=60)
    p_true = jax.tree.map(lambda x: x[0], jaxleg.perturb(jax.random.key(3), P_NOM, 1, com_spread=0.3,
                                                         mass_spread=0.2, inertia_spread=0.2))
    log = jaxleg.rollout(config, p_true, P_NOM, REF, jaxleg.LoopSettings.default(p0=1.0), jax.random.key(0))
    model = jaxleg.make_model("inertial", P_NOM)
    fit = jaxleg.identification.trajectory_fit(config, model, log.q, log.qd, log.tau, iters=400, physical=True,
                                               progress=False)  # at 150: 0.31 of the nominal leg's error
    assert fit.losses.min() < 2e-3 * fit.losses[0]
    assert bool(jaxleg.is_physical(fit.theta))
    offline = jaxleg.identification.least_squares(model, log.q, log.qd, log.qdd, log.tau)  # the identifiable part
    error = lambda theta: float(np.linalg.norm(offline.projector @ (theta - log.theta_true[-1]))
                                / np.linalg.norm(offline.projector @ log.theta_true[-1]))
    assert error(fit.theta) < 0.1 * error(log.theta_hat[0])  # from the nominal leg most of the way to the truth
    with pytest.raises(ValueError, match="physical = True with 5 parameters"):
        jaxleg.identification.trajectory_fit(CONFIG, jaxleg.make_model("com", P_NOM), log.q, log.qd, log.tau, physical=True)


def test_offline_least_squares_identifies_a_robot_and_its_joint_friction():
    """The branched test tree (5 joints, a slide among them), its plant's masses and first moments off and with
    per-joint damping and Coulomb friction: its base parameters and each joint's friction, exactly."""
    import jax.numpy as jnp
    from test_robot_loop import _run
    effects = jaxleg.PlantEffects.none(jnp.float64, 5, damping=[0.3, 0.5, 0.2, 0.4, 0.1],
                                       friction=[0.8, 0.5, 0.6, 0.3, 0.2], friction_velocity=0.05)
    robot, log = _run("branched", "base", 150, effects=effects)
    model = jaxleg.make_model("base", robot.params(jnp.float64))
    fit = jaxleg.identification.least_squares(model, log.q, log.qd, log.qdd, log.tau, friction_velocity=0.05)
    assert int(fit.rank) == model.basis.shape[1] + 2 * robot.nv  # every base parameter and friction coefficient
    np.testing.assert_allclose(fit.friction, np.concatenate([effects.damping, effects.friction]), rtol=1e-7)
    assert _rel(fit, log.theta_true[-1]) < 1e-7


@pytest.mark.slow  # 90 s: the gradient through a 5-joint tree's simulation
def test_trajectory_fit_on_a_robot_keeps_every_iterate_physical_and_reduces_the_loss():
    import jax.numpy as jnp
    from test_robot_loop import _run
    robot, log = _run("branched", "inertial", 30, p0=1.0, estimator="rls-physical")
    config = jaxleg.LoopConfig(params="inertial", estimator="rls-physical", n_steps=30).validate()
    model = jaxleg.make_model("inertial", robot.params(jnp.float64))
    fit = jaxleg.identification.trajectory_fit(config, model, log.q, log.qd, log.tau, iters=20, physical=True,
                                               progress=False)
    assert fit.losses.min() < 0.1 * fit.losses[0] and bool(jaxleg.is_physical(fit.theta))
