"""Regressors: Y @ theta reproduces the dynamics; identifiability is well defined."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxleg
from helpers import over_states, random_leg, states

ATOL = 1e-11  # N m, float64

inverse = over_states(jaxleg.inverse_dynamics)
inertial_regressor = over_states(jaxleg.inertial_regressor)
com_regressor = over_states(jaxleg.com_regressor)


@pytest.mark.parametrize("seed", range(5))
def test_inertial_regressor_times_parameters_is_inverse_dynamics(seed):
    p = random_leg(seed)
    q, qd, qdd = states(seed, 30)
    y = inertial_regressor(p, q, qd, qdd)
    tau = inverse(p, q, qd, qdd)
    assert y.shape == (30, 4, 20)
    np.testing.assert_allclose(y @ jaxleg.inertial_parameters(p), tau, atol=ATOL)


def test_inertial_regressor_depends_only_on_lengths_and_gravity():
    p, other = random_leg(0), random_leg(1)
    other = other.replace(upper_length=p.upper_length, lower_length=p.lower_length)
    q, qd, qdd = states(0, 5)
    np.testing.assert_allclose(inertial_regressor(p, q, qd, qdd),
                               inertial_regressor(other, q, qd, qdd))


def test_inertial_parameters_layout():
    p = random_leg(2)
    pi = np.asarray(jaxleg.inertial_parameters(p))
    m, c, i_c = float(p.mass[1]), np.asarray(p.com[1]), np.asarray(p.inertia[1])
    i_o = i_c + m * (c @ c * np.eye(3) - np.outer(c, c))  # parallel axis theorem
    np.testing.assert_allclose(pi[10:], [m, *(m * c), i_o[0, 0], i_o[0, 1], i_o[1, 1], i_o[0, 2],
                                         i_o[1, 2], i_o[2, 2]], rtol=1e-14)
    assert jaxleg.INERTIAL_NAMES[10] == "lower.m" and jaxleg.INERTIAL_NAMES[-1] == "lower.Izz"


@pytest.mark.parametrize("seed", range(5))
def test_com_regressor_reproduces_legs_with_other_com_distances(seed):
    p_nom = random_leg(seed)
    rng = np.random.default_rng(seed)
    lc = np.asarray(p_nom.com[:, 2]) * rng.uniform(0.6, 1.4, 2)
    p_true = p_nom.replace(com=p_nom.com.at[:, 2].set(lc))
    theta = jaxleg.com_parameters(p_true) / jaxleg.com_parameters(p_nom)
    q, qd, qdd = states(seed + 10, 30)
    phi = com_regressor(p_nom, q, qd, qdd)
    tau_true = inverse(p_true, q, qd, qdd)
    tau_nom = inverse(p_nom, q, qd, qdd)
    assert phi.shape == (30, 4, 5)
    np.testing.assert_allclose(phi @ theta, tau_true, atol=ATOL)
    np.testing.assert_allclose(phi @ jnp.ones(5), tau_nom, atol=ATOL)
    np.testing.assert_allclose(jaxleg.com_parameters(p_true), [lc[0]**2, lc[0], lc[1]**2, lc[1], 1.0])


@pytest.mark.parametrize("params", jaxleg.PARAMETRISATIONS)
def test_model_regressor_times_theta_is_the_plants_inverse_dynamics(params):
    # the controllers' regressor: Newton-Euler once per basis column, against the Lagrangian's torque
    p_nom = random_leg(3)
    p_true = p_nom.replace(com=p_nom.com.at[:, 2].multiply(jnp.array([1.3, 0.8])))
    theta = {"com": jaxleg.com_parameters(p_true) / jaxleg.com_parameters(p_nom),
             "inertial": jaxleg.inertial_parameters(p_true),
             "base": jaxleg.base_map(p_nom) @ jaxleg.inertial_parameters(p_true)}[params]
    model = jaxleg.make_model(params, p_nom)
    q, qd, qdd = states(7, 20)
    y = jax.vmap(lambda *s: jaxleg.regressor(model, *s))(q, qd, qdd)
    assert y.shape == (20, 4, theta.shape[0])
    np.testing.assert_allclose(y @ theta, inverse(p_true, q, qd, qdd), atol=ATOL)


identifiability = jax.jit(jaxleg.identifiability, static_argnums=2)


def test_identifiability_rank_is_stable_and_null_space_is_torque_free():
    p = random_leg(0)
    ranks = [int(identifiability(p, jax.random.key(s), 100).rank) for s in range(4)]
    assert len(set(ranks)) == 1 and 0 < ranks[0] < 20
    ident = identifiability(p, jax.random.key(0), 100)
    null = ident.base[ranks[0]:]
    # on fresh states the null-space directions move no joint torque
    q, qd, qdd = states(99, 20)
    y = inertial_regressor(p, q, qd, qdd)
    assert np.abs(y @ null.T).max() < 1e-10 * np.abs(y).max()
    # ...while every identifiable direction does
    assert np.all(np.linalg.norm((y @ ident.base[:ranks[0]].T).reshape(-1, ranks[0]), axis=0) > 1e-3)
    # the upper link's mass never shows in the torques: its frame origin is fixed
    assert np.abs(null[:, 0]).max() > 0.99
