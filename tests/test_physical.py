"""Physical consistency: the pseudo-inertia test, projection, log-Cholesky, and an estimator that stays physical."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxleg
from jaxleg import _physical
from helpers import random_leg


def _perturbed_parameters(n, seed, size=0.5):
    """n parameter vectors (n, 20) around a random leg's, many of them not physical."""
    pi = jaxleg.inertial_parameters(random_leg(seed))
    noise = np.random.default_rng(seed).normal(size=(n, 20)) * size * np.abs(np.asarray(pi))
    return pi + noise


def _valid_leg(p, pi) -> bool:
    """The independent oracle: LegParams' own checks (mass > 0, inertia about the CoM SPD, triangle inequality)."""
    leg = jaxleg.params_from_inertial(p, pi)
    try:
        jaxleg.LegParams(**{k: np.asarray(getattr(leg, k)) for k in ("upper_length", "lower_length", "mass", "com",
                                                                      "inertia", "gravity")})
        return True
    except ValueError:
        return False


def test_is_physical_equals_the_eigenvalues_of_the_pseudo_inertia_and_a_valid_leg():
    p = random_leg(0)
    pis = _perturbed_parameters(300, 0, size=0.005)  # the physical set is thin: slender links
    flags = np.asarray(jaxleg.is_physical(pis))
    assert 0.05 < flags.mean() < 0.95  # both kinds are exercised
    for pi, flag in zip(np.asarray(pis), flags):
        eig = [np.linalg.eigvalsh(np.asarray(jaxleg.pseudo_inertia(jnp.asarray(pi[10 * i:10 * i + 10]))))
               for i in range(2)]
        assert flag == (min(e.min() for e in eig) > 0)
        assert flag == _valid_leg(p, jnp.asarray(pi))
    assert not bool(jaxleg.is_physical(jnp.full(20, jnp.nan)))


def test_params_from_inertial_inverts_inertial_parameters():
    p = random_leg(1)
    back = jaxleg.params_from_inertial(p, jaxleg.inertial_parameters(p))
    for field in ("mass", "com", "inertia"):
        np.testing.assert_allclose(getattr(back, field), getattr(p, field), atol=1e-12)


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_projection_gives_physical_legs_and_leaves_physical_ones_alone(dtype):
    p = random_leg(2)
    pis = _perturbed_parameters(200, 2).astype(dtype)
    projected = jax.jit(jax.vmap(jaxleg.project_physical))(pis)
    assert bool(jnp.all(jaxleg.is_physical(projected)))
    if dtype == jnp.float64:
        assert all(_valid_leg(p, x) for x in projected[:50])
    physical = pis[jaxleg.is_physical(pis)]
    np.testing.assert_array_equal(jax.vmap(jaxleg.project_physical)(physical), physical)
    # the nearest PSD matrix: J - proj(J) is negative semi-definite (the floor aside, 1e-5 of the largest)
    j = jaxleg.pseudo_inertia(pis[0, :10].astype(jnp.float64))
    jp = jaxleg.pseudo_inertia(projected[0, :10].astype(jnp.float64))
    assert np.linalg.eigvalsh(np.asarray(j - jp)).max() <= 2e-5 * np.abs(np.linalg.eigvalsh(np.asarray(j))).max()


def test_log_cholesky_is_physical_everywhere_and_inverts():
    p = random_leg(3)
    phi = jnp.asarray(np.random.default_rng(3).normal(size=(200, 20)) * 2.0)
    pis = jax.vmap(jaxleg.from_log_cholesky)(phi)
    assert bool(jnp.all(jaxleg.is_physical(pis)))
    assert all(_valid_leg(p, x) for x in pis[:50])
    moderate = phi / 2.0  # a round trip through J loses digits as J's condition number grows
    np.testing.assert_allclose(jax.vmap(jaxleg.to_log_cholesky)(jax.vmap(jaxleg.from_log_cholesky)(moderate)),
                               moderate, rtol=1e-8, atol=1e-8)
    pi = jaxleg.inertial_parameters(p)
    np.testing.assert_allclose(jaxleg.from_log_cholesky(jaxleg.to_log_cholesky(pi)), pi, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("dtype, rtol", [(jnp.float64, 1e-12), (jnp.float32, 1e-5)])
def test_log_cholesky_regressor_is_y_times_the_jacobian(dtype, rtol):
    # the oracle: forward-mode differentiation of from_log_cholesky, then a matrix product in float64
    rng = np.random.default_rng(5)
    for _ in range(5):
        y, phi = rng.normal(size=(4, 20)), rng.normal(size=20)
        expected = y @ np.asarray(jax.jacfwd(jaxleg.from_log_cholesky)(jnp.asarray(phi)))
        got = _physical.log_cholesky_regressor(jnp.asarray(y, dtype), jnp.asarray(phi, dtype))
        assert got.dtype == dtype
        np.testing.assert_allclose(got, expected, rtol=rtol, atol=rtol * np.abs(expected).max())


def _regression(seed, n, noise):
    """Regression pairs (Y (n, 4, 20), tau (n, 4)) of a random leg at random states, with torque noise (N m)."""
    p = random_leg(seed)
    q, qd, qdd = jaxleg.random_states(jax.random.key(seed), n)
    y = jax.vmap(jaxleg.inertial_regressor_ne, (None, 0, 0, 0))(p, q, qd, qdd)
    tau = y @ jaxleg.inertial_parameters(p)
    tau = tau + noise * jnp.asarray(np.random.default_rng(seed).normal(size=tau.shape))
    return p, y, tau


@pytest.mark.parametrize("noise", [0.0, 30.0])
def test_physical_estimator_is_always_physical_and_approaches_the_truth(noise):
    p, y, tau = _regression(4, 600, noise)
    start = jax.tree.map(lambda x: x[0], jaxleg.perturb(jax.random.key(1), p, 1, com_spread=0.3, mass_spread=0.3,
                                                        inertia_spread=0.3))
    est = jaxleg.rls_physical(p0=1.0)
    _, states = jax.lax.scan(lambda s, yt: (est.update(s, jaxleg.Measurement(*yt)),) * 2, est.init(jaxleg.inertial_parameters(start)),
                             (y, tau))
    assert bool(jnp.all(jaxleg.is_physical(states.theta_hat)))
    if noise == 0.0:  # the torques it predicts at other states approach the true leg's (slowly: the early
        check_y = _regression(6, 50, 0.0)[1]  # linearisation errors stay in P)
        truth = check_y @ jaxleg.inertial_parameters(p)
        error = lambda k: float(jnp.abs(check_y @ states.theta_hat[k] - truth).max() / jnp.abs(truth).max())
        assert error(-1) < 2e-3 and error(-1) < 0.8 * error(50) and error(50) < 0.2 * error(0)
    else:  # plain RLS on the same data leaves the physical legs
        plain = jaxleg.rls_sqrt(p0=1.0)
        _, plain_states = jax.lax.scan(lambda s, yt: (plain.update(s, jaxleg.Measurement(*yt)),) * 2,
                                       plain.init(jaxleg.inertial_parameters(start)), (y, tau))
        assert not bool(jnp.all(jaxleg.is_physical(plain_states.theta_hat)))


def test_physical_estimator_in_the_closed_loop_never_leaves_the_physical_legs():
    p_nom = jaxleg.LegParams.default()
    p_true = jax.tree.map(lambda x: x[0], jaxleg.perturb(jax.random.key(3), p_nom, 1, com_spread=0.3,
                                                         mass_spread=0.2, inertia_spread=0.2))
    config = jaxleg.LoopConfig(params="inertial", estimator="rls-physical", n_steps=300).validate()
    settings = jaxleg.LoopSettings.default(p0=1.0, q_noise=1e-3, qd_noise=1e-2)
    log = jaxleg.rollout(config, p_true, p_nom, jaxleg.default_multisine(), settings, jax.random.key(0))
    assert bool(jnp.all(log.physical)) and not bool(log.diverged[-1])
    assert float(log.rel_error[-1]) < 0.1 * float(log.rel_error[0])
    with pytest.raises(ValueError, match="LoopConfig.estimator = 'rls-physical' with params = 'com'"):
        jaxleg.LoopConfig(params="com", estimator="rls-physical").validate()
