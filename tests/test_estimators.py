"""RLS: agrees with batch least squares; the square-root form stays definite in float32."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxleg
from helpers import random_leg


def _leg_regressors(n, seed, dtype=jnp.float64, params="com"):
    p = random_leg(seed)
    model = jaxleg.make_model(params, p)
    q, qd, qdd = jaxleg.random_states(jax.random.key(seed), n, jnp.float64)
    y = jax.jit(jax.vmap(lambda q, qd, qdd: jaxleg.regressor(model, q, qd, qdd)))(q, qd, qdd)
    theta = jnp.asarray(np.random.default_rng(seed).uniform(0.5, 1.5, y.shape[-1]))
    return y.astype(dtype), (y @ theta).astype(dtype), theta


@pytest.mark.parametrize("name", jaxleg.RLS_ESTIMATORS)
def test_rls_equals_regularised_batch_least_squares(name):
    y, tau, _ = _leg_regressors(60, 0)
    tau = tau + 0.05 * jnp.asarray(np.random.default_rng(1).normal(size=tau.shape))  # noisy: no exact fit
    p0, r = 3.0, 0.5
    est = jaxleg.make_estimator(name, p0=p0, noise=r)
    theta0 = jnp.full(5, 0.9)
    state = jax.lax.scan(lambda s, yt: (est.update(s, jaxleg.Measurement(*yt)), None), est.init(theta0), (y, tau))[0]
    # oracle: argmin |theta - theta0|^2 / p0 + sum |tau - Y theta|^2 / r, solved in one go
    a = np.eye(5) / p0 + np.einsum("kij,kil->jl", y, y) / r
    b = np.asarray(theta0) / p0 + np.einsum("kij,ki->j", y, tau) / r
    np.testing.assert_allclose(state.theta_hat, np.linalg.solve(a, b), rtol=1e-9)
    np.testing.assert_allclose(est.covariance(state), np.linalg.inv(a), rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(est.covariance_trace(state), np.trace(np.linalg.inv(a)), rtol=1e-8)


@pytest.mark.parametrize("name", jaxleg.RLS_ESTIMATORS)
def test_rls_with_a_rank_deficient_prior_equals_least_squares_in_its_range(name):
    """init's shape: P0 = p0 V V^T (V (5, 3) orthonormal) keeps theta in theta0 + range(V)."""
    y, tau, _ = _leg_regressors(30, 4)
    v = np.linalg.qr(np.random.default_rng(2).normal(size=(5, 3)))[0]
    p0, r, theta0 = 2.0, 0.5, jnp.full(5, 0.9)
    est = jaxleg.make_estimator(name, p0=p0, noise=r)
    state = jax.lax.scan(lambda s, yt: (est.update(s, jaxleg.Measurement(*yt)), None),
                         est.init(theta0, jnp.asarray(v @ v.T)), (y, tau))[0]
    # oracle: theta = theta0 + V a, a = argmin |a|^2 / p0 + sum |tau - Y theta|^2 / r
    yv = np.einsum("kij,jl->kil", y, v)
    a = np.eye(3) / p0 + np.einsum("kij,kil->jl", yv, yv) / r
    b = np.einsum("kij,ki->j", yv, tau - np.einsum("kij,j->ki", y, theta0)) / r
    np.testing.assert_allclose(state.theta_hat, theta0 + v @ np.linalg.solve(a, b), rtol=1e-9)
    np.testing.assert_allclose(est.covariance(state), v @ np.linalg.inv(a) @ v.T, rtol=1e-7, atol=1e-12)


@pytest.mark.parametrize("form", ["columns", "whole"])
def test_both_square_root_forms_equal_regularised_least_squares(form):
    """Carlson's columns (a GPU's, the kernels') and Potter's whole root (a CPU's) give the oracle's theta and P;
    Carlson's root stays upper triangular (its kernels carry only that triangle), Potter's does not."""
    from jaxleg._estimators import SqrtRLSState, _sqrt_update
    y, tau, _ = _leg_regressors(40, 5)
    p0, r, lam, theta0 = 3.0, 0.5, 0.95, jnp.full(5, 0.9)
    state = jaxleg.rls_sqrt(p0=p0).init(theta0)
    assert isinstance(state, SqrtRLSState)
    state = jax.lax.scan(lambda s, yt: (_sqrt_update(s, *yt, lam, r, jnp.inf, form), None), state, (y, tau))[0]
    # oracle: argmin lam^k |theta - theta0|^2 / p0 + sum_i lam^(k - 1 - i) |tau_i - Y_i theta|^2 / r
    k, w = len(y), lam ** np.arange(len(y) - 1, -1, -1.0)
    a = lam**k * np.eye(5) / p0 + np.einsum("k,kij,kil->jl", w, y, y) / r
    b = lam**k * np.asarray(theta0) / p0 + np.einsum("k,kij,ki->j", w, y, tau) / r
    np.testing.assert_allclose(state.theta_hat, np.linalg.solve(a, b), rtol=1e-9)
    np.testing.assert_allclose(state.sqrt_cov @ state.sqrt_cov.T, np.linalg.inv(a), rtol=1e-8, atol=1e-14)
    lower = np.max(np.abs(np.tril(state.sqrt_cov, -1)))
    assert lower == 0.0 if form == "columns" else lower > 1e-3 * np.max(np.abs(state.sqrt_cov))


def test_potter_sequence_is_the_measurements_rank_one_updates_of_p_in_turn():
    """potter_sequence against its definition: m scalar updates of P = S S^T in turn, P <- P - P y y^T P / alpha
    with alpha = r + y^T P y, for a full (not triangular) root; the gains P_{i-1} y_i and 1 / sqrt(alpha_i)."""
    from jaxleg._square_root import potter_sequence
    rng = np.random.default_rng(7)
    n, m, r = 6, 4, 0.3
    root, y = rng.normal(size=(n, n)), rng.normal(size=(m, n))
    new, gains, inverses = potter_sequence(jnp.asarray(root), jnp.asarray(y), r)
    cov = root @ root.T
    for i in range(m):
        k = cov @ y[i]
        alpha = r + y[i] @ k
        np.testing.assert_allclose(gains[i], k, rtol=1e-12)
        np.testing.assert_allclose(inverses[i], alpha**-0.5, rtol=1e-12)
        cov = cov - np.outer(k, k) / alpha
    np.testing.assert_allclose(new @ new.T, cov, rtol=1e-10, atol=1e-13)


def test_plain_rls_turns_nan_where_its_innovation_matrix_is_indefinite():
    """The rls docstring: r I + Y P Y^T not positive definite (a P gone indefinite) gives NaN, not a gain."""
    y, tau, _ = _leg_regressors(1, 3)
    est = jaxleg.rls(noise=1.0)
    sick = est.init(jnp.ones(5))._replace(cov=-1e3 * jnp.eye(5))  # r I + Y P Y^T = I - 1e3 Y Y^T
    assert not np.all(np.linalg.eigvalsh(np.eye(4) - 1e3 * np.asarray(y[0] @ y[0].T)) > 0)
    assert np.all(np.isnan(np.asarray(est.update(sick, jaxleg.Measurement(y[0], tau[0])).theta_hat)))
    healthy = est.update(est.init(jnp.ones(5)), jaxleg.Measurement(y[0], tau[0]))
    assert np.all(np.isfinite(np.asarray(healthy.theta_hat)))


@pytest.mark.parametrize("name", jaxleg.RLS_ESTIMATORS)
def test_forgetting_weights_old_data_down(name):
    y, tau, _ = _leg_regressors(40, 1)
    lam, p0 = 0.9, 2.0
    est = jaxleg.make_estimator(name, p0=p0, forgetting=lam)
    state = jax.lax.scan(lambda s, yt: (est.update(s, jaxleg.Measurement(*yt)), None), est.init(jnp.zeros(5)), (y, tau + 0.1))[0]
    k = len(y)
    w = lam ** np.arange(k - 1, -1, -1)  # weight of measurement i after the last update
    a = lam**k * np.eye(5) / p0 + np.einsum("k,kij,kil->jl", w, y, y)
    b = np.einsum("k,kij,ki->j", w, y, tau + 0.1)
    np.testing.assert_allclose(state.theta_hat, np.linalg.solve(a, b), rtol=1e-8)


def test_sqrt_rls_stays_definite_in_float32_over_1e5_updates():
    n = 100_000
    y64, tau64, theta = _leg_regressors(1000, 2)
    idx = jnp.asarray(np.random.default_rng(0).integers(0, 1000, n))
    y, tau = y64.astype(jnp.float32)[idx], tau64.astype(jnp.float32)[idx]
    est = jaxleg.rls_sqrt(forgetting=jnp.float32(0.995), p0=jnp.float32(1e3))

    @jax.jit
    def run(y, tau):
        return jax.lax.scan(lambda s, yt: (est.update(s, jaxleg.Measurement(*yt)), None), est.init(jnp.ones(5, jnp.float32)), (y, tau))[0]
    state = run(y, tau)
    p = np.asarray(est.covariance(state), np.float64)
    assert state.theta_hat.dtype == jnp.float32 and int(state.count) == n
    assert np.all(np.isfinite(state.theta_hat)) and np.all(np.isfinite(p))
    np.testing.assert_array_equal(p, p.T)  # S S^T is symmetric by construction
    assert np.linalg.eigvalsh(p).min() > 0
    np.testing.assert_allclose(state.theta_hat, theta, rtol=1e-3)


def test_covariance_cap_bounds_windup():
    y, tau, _ = _leg_regressors(20, 3, params="inertial")  # rank deficient: P winds up in the null space
    for name in jaxleg.RLS_ESTIMATORS:
        est = jaxleg.make_estimator(name, p0=1.0, forgetting=0.9, max_trace=50.0)
        state = jax.lax.scan(lambda s, yt: (est.update(s, jaxleg.Measurement(*yt)), None), est.init(jnp.zeros(20)),
                             (jnp.tile(y, (20, 1, 1)), jnp.tile(tau, (20, 1))))[0]
        assert float(jnp.trace(est.covariance(state))) <= 50.0 * (1 + 1e-9)


@pytest.mark.parametrize("name", jaxleg.ESTIMATORS)
def test_every_estimator_names_the_measurement_field_it_lacks(name):
    est = jaxleg.make_estimator(name)
    state = est.init(jnp.ones(20 if name == "rls-physical" else 5))
    y, tau = jnp.ones((4, state.theta_hat.shape[0])), jnp.ones(4)
    tracking = name in jaxleg.TRACKING_ESTIMATORS
    missing = jaxleg.Measurement(None, tau, y, tau, 0.01) if name == "composite" else (
        jaxleg.Measurement(y, tau) if tracking else jaxleg.Measurement(tracking_regressor=y, sliding=tau, dt=0.01))
    field = "regressor" if name == "composite" else ("tracking_regressor" if tracking else "regressor")
    with pytest.raises(ValueError, match=f"Measurement.{field} = None; expected an array for the estimator '{name}'"):
        est.update(state, missing)
    full = est.update(state, jaxleg.Measurement(y, tau, y, tau, 0.01))  # every field: each reads its own
    assert type(full) is type(state) and int(full.count) == 1
