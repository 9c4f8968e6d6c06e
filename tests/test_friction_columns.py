"""Friction columns: the online estimators recover the plant's damping, Coulomb friction and sensor bias."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxleg

P_NOM = jaxleg.LegParams.default()
P_TRUE = P_NOM.replace(com=P_NOM.com.at[:, 2].multiply(1.15))
EFFECTS = jaxleg.PlantEffects.none(damping=0.05, friction=0.1, sensor_bias=0.05)  # N m s/rad, N m, N m
SETTINGS = jaxleg.LoopSettings.default(p0=1e6, effects=EFFECTS)


def _run(friction_columns: bool):
    config = jaxleg.LoopConfig(n_steps=500, friction_columns=friction_columns)
    return jaxleg.rollout(config, P_TRUE, P_NOM, jaxleg.default_multisine(), SETTINGS, jax.random.key(0))


def test_friction_columns_recover_the_plants_effects_where_five_parameters_cannot():
    plain, fitted = _run(False), _run(True)
    assert plain.theta_hat.shape[1] == 5 and fitted.theta_hat.shape[1] == 5 + jaxleg.FRICTION_COLUMNS
    # the plant's own values are the truth of the extra entries
    np.testing.assert_allclose(fitted.theta_true[-1, 5:], [0.05] * 4 + [0.1] * 4 + [0.05] * 4)
    np.testing.assert_allclose(fitted.theta_hat[-1, 5:], fitted.theta_true[-1, 5:], rtol=0.05)
    assert float(fitted.rel_error[-1]) < 1e-2 < 0.1 < float(plain.rel_error[-1])
    tracking = lambda log: float(np.sqrt(np.mean((log.q - log.q_ref)[-200:] ** 2)))
    assert tracking(fitted) < 0.1 * tracking(plain)  # the compensated friction no longer drags the leg


def test_friction_columns_are_refused_for_the_pure_tracking_law():
    with pytest.raises(ValueError, match="LoopConfig.friction_columns"):
        jaxleg.LoopConfig(controller="slotine-li", estimator="slotine-li", friction_columns=True).validate()


def test_the_physical_estimator_keeps_friction_coefficients_as_linear_coordinates():
    est = jaxleg.rls_physical(p0=1.0)
    theta0 = jnp.concatenate([jaxleg.inertial_parameters(P_NOM), jnp.full(jaxleg.FRICTION_COLUMNS, 0.3)])
    state = est.init(theta0)
    np.testing.assert_allclose(state.theta_hat, theta0)
    np.testing.assert_allclose(state.coords[20:], 0.3)  # past the 20 log-Cholesky coordinates: the values themselves
    np.testing.assert_allclose(jaxleg.from_log_cholesky(state.coords[:20]), theta0[:20], rtol=1e-10)
