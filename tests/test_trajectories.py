"""Reference trajectories: derivatives against autodiff of q(t), limits, rest-to-rest ends."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxleg


def _check_derivatives(traj, times):
    q = lambda t: traj(t).q
    for t in times:
        t = jnp.asarray(t)
        ref = traj(t)
        np.testing.assert_allclose(ref.qd, jax.jacfwd(q)(t), atol=1e-9)
        np.testing.assert_allclose(ref.qdd, jax.jacfwd(jax.jacfwd(q))(t), atol=1e-7)


def test_multisine_derivatives_and_limits():
    traj = jaxleg.default_multisine()
    _check_derivatives(traj, np.linspace(0.0, 7.0, 13))
    qs = jax.vmap(lambda t: traj(t).q)(jnp.linspace(0.0, 20.0, 4001))
    assert np.all(qs >= traj.lower - 1e-12) and np.all(qs <= traj.upper + 1e-12)


def test_multisine_is_scaled_into_limits_and_differentiable():
    big = jaxleg.multisine(np.zeros(4) + [0, 0, 0, 1.0], np.full((4, 2), 2.0), np.zeros((4, 2)), 0.5)
    qs = jax.vmap(lambda t: big(t).q)(jnp.linspace(0.0, 4.0, 2001))
    assert np.all(qs >= big.lower - 1e-12) and np.all(qs <= big.upper + 1e-12)
    assert np.max(qs[:, 0]) > 0.8 * float(big.upper[0])  # scaled down, not flattened
    grad = jax.grad(lambda a: jnp.sum(big._replace(sin_coef=a)(0.3).q ** 2))(big.sin_coef)
    assert np.all(np.isfinite(grad)) and np.any(grad != 0)


def test_quintic_is_rest_to_rest_through_waypoints():
    wp = np.array([[0.0, 0.0, 0.0, 0.5], [0.5, 0.3, -0.2, 1.0], [0.1, -0.2, 0.3, 0.7]])
    traj = jaxleg.quintic(wp, [0.0, 1.0, 3.0])
    for t, w in zip([0.0, 1.0, 3.0], wp):
        ref = traj(jnp.asarray(t))
        np.testing.assert_allclose(ref.q, w, atol=1e-12)
        np.testing.assert_allclose(ref.qd, 0.0, atol=1e-12)
        np.testing.assert_allclose(ref.qdd, 0.0, atol=1e-12)
    _check_derivatives(traj, [0.3, 0.77, 1.5, 2.9])
    after = traj(jnp.asarray(5.0))
    np.testing.assert_allclose(after.q, wp[-1])
    np.testing.assert_allclose(after.qd, 0.0)


@pytest.mark.parametrize("kwargs, field", [
    (dict(waypoints=np.zeros((1, 4)), times=[0.0]), "waypoints"),
    (dict(waypoints=np.zeros((2, 4)), times=[1.0, 0.0]), "times"),
])
def test_quintic_rejects_bad_input(kwargs, field):
    with pytest.raises(ValueError, match=field):
        jaxleg.quintic(**kwargs)


def test_multisine_rejects_bad_input():
    with pytest.raises(ValueError, match="hip_y"):
        jaxleg.multisine(np.zeros(4), np.zeros((4, 1)), np.zeros((4, 1)), 1.0,
                         lower=[-1, -1.6, -1, 0], upper=[1, 1.6, 1, 2])
    with pytest.raises(ValueError, match="center"):
        jaxleg.multisine(np.zeros(4), np.zeros((4, 1)), np.zeros((4, 1)), 1.0)  # knee 0 below its limit
    with pytest.raises(ValueError, match="base_frequency"):
        jaxleg.multisine(np.array([0, 0, 0, 1.0]), np.zeros((4, 1)), np.zeros((4, 1)), 0.0)
