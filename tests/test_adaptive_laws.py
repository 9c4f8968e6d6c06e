"""Slotine-Li: the Christoffel-form regressor, Lyapunov decrease, and the closed loop."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxleg
from jaxleg import _controllers
from helpers import random_leg, states

P_NOM = jaxleg.LegParams.default()
P_TRUE = P_NOM.replace(com=P_NOM.com.at[:, 2].multiply(1.2))
REF = jaxleg.default_multisine()
GAINS = jaxleg.Gains.default()


@pytest.mark.parametrize("params", jaxleg.PARAMETRISATIONS)
def test_slotine_li_torque_is_m_qddr_plus_christoffel_c_qdr_plus_g(params):
    """Against the Lagrangian reference's M, Christoffel C and G (independent of Newton-Euler)."""
    leg = random_leg(7)
    model = jaxleg.make_model(params, leg)
    theta = jaxleg.nominal_theta(params, leg)
    q, qd, qdd = states(8, 20)
    qd_r, qdd_r = np.flip(qd, 0), np.flip(qdd, 0)
    fast = jax.vmap(lambda *a: _controllers.slotine_li_torque(model, theta, *a))(q, qd, qd_r, qdd_r)
    slow = jax.vmap(lambda q, qd, qd_r, qdd_r: jaxleg.mass_matrix(leg, q) @ qdd_r
                    + jaxleg.coriolis_matrix(leg, q, qd) @ qd_r + jaxleg.gravity_torque(leg, q))(q, qd, qd_r, qdd_r)
    np.testing.assert_allclose(fast, slow, rtol=1e-10, atol=1e-10)
    y = jax.vmap(lambda *a: _controllers.slotine_li_regressor(model, *a))(q, qd, qd_r, qdd_r)
    np.testing.assert_allclose(jnp.einsum("kij,j->ki", y, theta), slow, rtol=1e-10, atol=1e-10)


def test_lyapunov_function_decreases_along_the_continuous_closed_loop():
    """V = s^T M s / 2 + theta_err^T Gamma^-1 theta_err / 2 with dV/dt = -s^T K_D s, exact measurements."""
    model = jaxleg.make_model("com", P_NOM)
    theta_true = jaxleg.true_theta(jaxleg.LoopConfig(), model, P_TRUE)
    kd_torque = 2.0 * jnp.ones(4)  # N m s/rad
    gamma = 0.5

    def rates(x, t):
        q, qd, theta = x
        qd_r, qdd_r, s = _controllers.slotine_li_signals(GAINS, q, qd, REF(t))
        y = _controllers.slotine_li_regressor(model, q, qd, qd_r, qdd_r)
        tau = y @ theta - kd_torque * s
        return qd, jaxleg.forward_dynamics_ne(P_TRUE, q, qd, tau), -gamma * y.T @ s

    def lyapunov(x, t):
        q, qd, theta = x
        s = _controllers.slotine_li_signals(GAINS, q, qd, REF(t))[2]
        err = theta - theta_true
        return 0.5 * s @ jaxleg.mass_matrix_ne(P_TRUE, q) @ s + 0.5 * err @ err / gamma, s @ (kd_torque * s)

    dt, n = 1e-3, 2000

    def rk4(x, t):
        add = lambda x, k, h: jax.tree.map(lambda a, b: a + h * b, x, k)
        k1 = rates(x, t)
        k2 = rates(add(x, k1, dt / 2), t + dt / 2)
        k3 = rates(add(x, k2, dt / 2), t + dt / 2)
        k4 = rates(add(x, k3, dt), t + dt)
        x1 = jax.tree.map(lambda a, b, c, d, e: a + dt / 6 * (b + 2 * c + 2 * d + e), x, k1, k2, k3, k4)
        return x1, lyapunov(x, t)
    r0 = REF(0.0)
    x0 = (r0.q + 0.05, r0.qd, jnp.ones(5))  # off the reference, wrong parameters
    _, (v, dissipation) = jax.lax.scan(lambda x, t: rk4(x, t), x0, jnp.arange(n) * dt)
    v, dissipation = np.asarray(v), np.asarray(dissipation)
    assert v[-1] < 0.8 * v[0]  # the tracking part decays; the parameter part only as excitation allows
    assert np.all(np.diff(v) <= 1e-9 * v[0])  # never increases (to integration error)
    # and at the rate the theory says: dV/dt = -s^T K_D s (trapezoid over each step)
    np.testing.assert_allclose(np.diff(v), -0.5 * dt * (dissipation[1:] + dissipation[:-1]), rtol=5e-3,
                               atol=1e-8 * v[0])


def test_slotine_li_in_the_closed_loop_tracks_and_adapts():
    config = jaxleg.LoopConfig(controller="slotine-li", estimator="slotine-li", n_steps=1000)
    settings = jaxleg.LoopSettings.default(p0=0.5)  # Gamma
    log = jaxleg.rollout(config, P_TRUE, P_NOM, REF, settings, jax.random.key(0))
    tracking = float(np.sqrt(np.mean((np.asarray(log.q) - np.asarray(log.q_ref))[-200:] ** 2)))
    assert not bool(log.diverged[-1]) and tracking < 0.03  # the 100 Hz hold's lag, uncompensated here
    # it adapts, but under the 100 Hz hold its estimate settles near 0.18, not 0: the gradient law
    # also absorbs the hold's lag (the same for Gamma 0.5 to 10; Gamma 50 diverges)
    assert float(log.rel_error[-1]) < 0.9 * float(log.rel_error[0])
    with pytest.raises(ValueError, match="slotine-li"):
        jaxleg.LoopConfig(controller="slotine-li").validate()


def test_normalised_gradient_never_moves_away_from_the_truth_on_exact_data():
    # V = |theta - theta*|^2 / Gamma falls by at least |e|^2 / (r + tr(Y Gamma Y^T)) per update
    p = random_leg(7)
    q, qd, qdd = states(7, 200)
    model = jaxleg.make_model("com", p)
    y = jax.vmap(lambda *s: jaxleg.regressor(model, *s))(q, qd, qdd)
    truth = jnp.asarray(np.random.default_rng(7).uniform(0.5, 1.5, 5))
    gamma, r = 3.0, 0.5
    est = jaxleg.gradient(p0=gamma, noise=r)
    _, thetas = jax.lax.scan(lambda s, yt: (est.update(s, jaxleg.Measurement(*yt)),) * 2, est.init(jnp.ones(5)), (y, y @ truth))
    theta = np.concatenate([np.ones((1, 5)), np.asarray(thetas.theta_hat)])
    v = np.sum((theta - np.asarray(truth)) ** 2, axis=1) / gamma
    e = np.einsum("kmn,kn->km", np.asarray(y), theta[:-1] - np.asarray(truth))
    bound = np.sum(e**2, axis=1) / (r + gamma * np.sum(np.asarray(y) ** 2, axis=(1, 2)))
    assert np.all(np.diff(v) <= -bound * (1 - 1e-9))
    assert v[-1] < v[0]


def test_composite_is_rls_plus_the_tracking_step():
    rng = np.random.default_rng(8)
    w, y_sl = jnp.asarray(rng.normal(size=(4, 5))), jnp.asarray(rng.normal(size=(4, 5)))
    tau, error = jnp.asarray(rng.normal(size=4)), jnp.asarray(rng.normal(size=4))
    comp, rls = jaxleg.composite(p0=2.0), jaxleg.rls_sqrt(p0=2.0)
    theta0 = jnp.ones(5)
    dt = 0.01
    measurement = jaxleg.Measurement(w, tau, y_sl, error / dt, dt)
    after = comp.update(comp.init(theta0), measurement)
    pair = rls.update(rls.init(theta0), measurement)  # the pair estimator reads the pair alone
    np.testing.assert_allclose(after.theta_hat, pair.theta_hat - rls.covariance(pair) @ y_sl.T @ error, rtol=1e-12)
    only_pair = comp.update(comp.init(theta0), measurement._replace(sliding=0 * error))
    np.testing.assert_allclose(only_pair.theta_hat, pair.theta_hat, rtol=1e-12)


def test_composite_adaptation_converges_where_the_tracking_law_alone_does_not():
    finals = {}
    for estimator in ("slotine-li", "composite"):  # the slotine-li program is the one compiled above
        config = jaxleg.LoopConfig(controller="slotine-li", estimator=estimator, n_steps=1000).validate()
        settings = jaxleg.LoopSettings.default(p0=jaxleg.DEFAULT_P0[estimator])
        log = jaxleg.rollout(config, P_TRUE, P_NOM, REF, settings, jax.random.key(0))
        assert not bool(log.diverged[-1])
        finals[estimator] = float(log.rel_error[-1])
    # the prediction error carries the information the 100 Hz hold hides from the sliding variable
    assert finals["composite"] < 0.02 < 0.1 < finals["slotine-li"]
