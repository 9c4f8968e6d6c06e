"""The Lagrangian dynamics against MuJoCo's C library and physical identities."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import jaxleg
from helpers import over_states, random_leg, states

LEGS = range(5)
N_STATES = 100
ATOL_TAU = 1e-9  # N m: float64 rounding; the two implementations share no code
RTOL_QDD = 1e-9  # relative to the acceleration's size, float64

inverse = over_states(jaxleg.inverse_dynamics)
forward = over_states(jaxleg.forward_dynamics)


def _mujoco(p):
    model = mujoco.MjModel.from_xml_string(jaxleg.mjx.to_mjcf(p))
    return model, mujoco.MjData(model)


@pytest.mark.parametrize("seed", LEGS)
def test_inverse_dynamics_matches_mj_inverse(seed):
    p = random_leg(seed)
    model, data = _mujoco(p)
    q, qd, qdd = states(100 + seed, N_STATES)
    ours = np.asarray(inverse(p, q, qd, qdd))
    for i in range(N_STATES):
        data.qpos[:], data.qvel[:], data.qacc[:] = q[i], qd[i], qdd[i]
        mujoco.mj_inverse(model, data)
        np.testing.assert_allclose(ours[i], data.qfrc_inverse, rtol=0, atol=ATOL_TAU)


@pytest.mark.parametrize("seed", LEGS)
def test_forward_dynamics_matches_mj_forward(seed):
    p = random_leg(seed)
    model, data = _mujoco(p)
    q, qd, _ = states(200 + seed, N_STATES)
    tau = np.random.default_rng(seed).uniform(-20, 20, (N_STATES, 4))
    ours = np.asarray(forward(p, q, qd, tau))
    for i in range(N_STATES):
        data.qpos[:], data.qvel[:], data.ctrl[:] = q[i], qd[i], tau[i]
        mujoco.mj_forward(model, data)
        scale = max(1.0, np.abs(data.qacc).max())
        np.testing.assert_allclose(ours[i], data.qacc, rtol=0, atol=RTOL_QDD * scale)


@jax.jit
@jax.vmap
def _mass_gravity_kinematics(p, q):
    return (jaxleg.mass_matrix(p, q), jaxleg.gravity_torque(p, q), jaxleg.forward_kinematics(p, q),
            jaxleg.tip_jacobian(p, q))


@pytest.mark.parametrize("seed", LEGS)
def test_mass_matrix_gravity_and_kinematics_match_mujoco(seed):
    p = random_leg(seed)
    model, data = _mujoco(p)
    q, _, _ = states(300 + seed, 20)
    legs = jax.tree.map(lambda x: jnp.broadcast_to(x, (len(q),) + x.shape), p)
    mass, grav, kin, tip_jac = jax.tree.map(np.asarray, _mass_gravity_kinematics(legs, q))
    full, jac = np.zeros((4, 4)), np.zeros((3, 4))
    lower = model.body("lower").id
    for i, qi in enumerate(q):
        data.qpos[:], data.qvel[:] = qi, 0.0
        mujoco.mj_forward(model, data)
        mujoco.mj_fullM(model, data, full)
        mujoco.mj_jacSite(model, data, jac, None, model.site("tip").id)
        np.testing.assert_allclose(mass[i], full, atol=1e-12)
        np.testing.assert_allclose(grav[i], data.qfrc_bias, atol=1e-11)
        np.testing.assert_allclose(kin.knee[i], data.xpos[lower], atol=1e-14)
        np.testing.assert_allclose(kin.rotations[i, 1], data.xmat[lower].reshape(3, 3), atol=1e-14)
        np.testing.assert_allclose(kin.rotations[i, 0], data.xmat[lower - 1].reshape(3, 3), atol=1e-14)
        np.testing.assert_allclose(kin.tip[i], data.site("tip").xpos, atol=1e-14)
        np.testing.assert_allclose(kin.com[i], data.xipos[1:], atol=1e-14)
        np.testing.assert_allclose(tip_jac[i], jac, atol=1e-13)


@jax.jit
def _properties(p, q, qd, qdd):
    def one(q, qd, qdd):
        m = jaxleg.mass_matrix(p, q)
        mdot = jax.jvp(lambda q: jaxleg.mass_matrix(p, q), (q,), (qd,))[1]
        c = jaxleg.coriolis_matrix(p, q, qd)
        g = jaxleg.gravity_torque(p, q)
        return m, mdot - 2.0 * c, m @ qdd + c @ qd + g, c @ qd + g, jaxleg.bias_torque(p, q, qd)
    return jax.vmap(one)(q, qd, qdd)


@pytest.mark.parametrize("seed", LEGS)
def test_mass_matrix_spd_skew_identity_and_christoffel_form(seed):
    p = random_leg(seed)
    q, qd, qdd = states(seed, 50)
    m, n, tau_mcg, cqd_g, bias = _properties(p, q, qd, qdd)
    np.testing.assert_allclose(m, jnp.swapaxes(m, 1, 2), atol=1e-14)
    assert np.all(np.linalg.eigvalsh(m) > 0)
    np.testing.assert_allclose(n, -jnp.swapaxes(n, 1, 2), atol=1e-11)
    np.testing.assert_allclose(tau_mcg, inverse(p, q, qd, qdd), atol=1e-11)
    np.testing.assert_allclose(bias, cqd_g, atol=1e-11)


@pytest.mark.parametrize("seed", LEGS)
def test_forward_after_inverse_is_identity(seed):
    p = random_leg(seed)
    q, qd, qdd = states(seed, 50)
    np.testing.assert_allclose(forward(p, q, qd, inverse(p, q, qd, qdd)), qdd, atol=1e-10)


def _energy(p, q, qd):
    return jaxleg.kinetic_energy(p, q, qd) + jaxleg.potential_energy(p, q)


@pytest.mark.parametrize("method, order", [("rk4", 4), ("euler", 1)])
def test_unactuated_swing_conserves_energy_to_integrator_order(method, order):
    p = random_leg(7)
    q0 = jnp.array([0.3, 0.4, -0.5, 0.8])
    qd0 = jnp.array([0.5, -0.3, 0.2, 0.4])
    duration = 0.4

    @jax.jit
    def drift(dt, n):
        def body(_, carry):
            q, qd, worst = carry
            q, qd, _ = jaxleg.plant_step(p, q, qd, jnp.zeros(4), dt, method)
            return q, qd, jnp.maximum(worst, jnp.abs(_energy(p, q, qd) - _energy(p, q0, qd0)))
        return jax.lax.fori_loop(0, n, body, (q0, qd0, jnp.zeros(())))[2]

    errors = np.array([float(drift(dt, int(round(duration / dt)))) for dt in (4e-3, 2e-3, 1e-3)])
    slopes = np.log2(errors[:-1] / errors[1:])
    assert np.all(slopes > order - 0.5), (errors, slopes)


def test_gimbal_lock_is_flagged_not_garbage():
    p = jaxleg.LegParams.default()
    q = jnp.array([0.1, jnp.pi / 2, 0.2, 0.3])
    fd = jax.jit(jaxleg.forward_dynamics)
    assert np.all(np.isnan(fd(p, q, jnp.zeros(4), jnp.ones(4))))
    assert np.all(np.isfinite(fd(p, q.at[1].add(-1e-2), jnp.zeros(4), jnp.ones(4))))


def test_jit_vmap_grad_over_legs():
    legs = [random_leg(s) for s in range(4)]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *legs)
    q, qd, qdd = states(0, 4)
    batched = jax.jit(jax.vmap(jaxleg.inverse_dynamics))(batch, q, qd, qdd)
    for i, leg in enumerate(legs):
        np.testing.assert_allclose(batched[i], inverse(leg, q[i:i + 1], qd[i:i + 1], qdd[i:i + 1])[0],
                                   atol=1e-12)

    # grad through inverse dynamics w.r.t. a mass, against central differences
    p = legs[0]

    @jax.jit
    def loss(m0):
        return jnp.sum(jaxleg.inverse_dynamics(p.replace(mass=p.mass.at[0].set(m0)), q[0], qd[0], qdd[0])**2)
    g = jax.grad(loss)(p.mass[0])
    h = 1e-6
    np.testing.assert_allclose(g, (loss(p.mass[0] + h) - loss(p.mass[0] - h)) / (2 * h), rtol=1e-6)


def test_float32_run_agrees_with_float64():
    p64 = random_leg(3)
    p32 = jax.tree.map(lambda x: x.astype(jnp.float32), p64)
    q, qd, qdd = states(1, 20)
    f32 = [x.astype(np.float32) for x in (q, qd, qdd)]
    tau32 = inverse(p32, *f32)
    assert tau32.dtype == jnp.float32
    np.testing.assert_allclose(tau32, inverse(p64, q, qd, qdd), rtol=1e-4, atol=1e-4)
    qdd32 = forward(p32, f32[0], f32[1], tau32)
    assert qdd32.dtype == jnp.float32 and np.all(np.isfinite(qdd32))
    np.testing.assert_allclose(qdd32, qdd, rtol=1e-2, atol=1e-2)


FAST_ATOL = 1e-10  # the fast Newton-Euler path against the Lagrangian reference, float64
inverse_ne = over_states(jaxleg.inverse_dynamics_ne)
forward_ne = over_states(jaxleg.forward_dynamics_ne)
regressor_ne = over_states(jaxleg.inertial_regressor_ne)
regressor = over_states(jaxleg.inertial_regressor)
masses_ne = jax.jit(jax.vmap(jaxleg.mass_matrix_ne, (None, 0)))
masses = jax.jit(jax.vmap(jaxleg.mass_matrix, (None, 0)))
biases_ne = jax.jit(jax.vmap(jaxleg.bias_torque_ne, (None, 0, 0)))


@pytest.mark.parametrize("seed", LEGS)
def test_newton_euler_fast_path_matches_lagrangian_reference(seed):
    p = random_leg(seed)
    q, qd, qdd = states(400 + seed, 50)
    tau = inverse(p, q, qd, qdd)
    np.testing.assert_allclose(inverse_ne(p, q, qd, qdd), tau, atol=FAST_ATOL)
    np.testing.assert_allclose(forward_ne(p, q, qd, tau), qdd, atol=FAST_ATOL)
    np.testing.assert_allclose(regressor_ne(p, q, qd, qdd), regressor(p, q, qd, qdd), atol=FAST_ATOL)
    np.testing.assert_allclose(masses_ne(p, q), masses(p, q), atol=FAST_ATOL)
    np.testing.assert_allclose(biases_ne(p, q, qd), inverse(p, q, qd, 0 * qdd), atol=FAST_ATOL)


def test_newton_euler_fast_path_keeps_float32():
    """The fast path's structural zeros and ones and Python constants promote nothing: float32 in, float32 out,
    near the float64 reference."""
    p64 = random_leg(5)
    p32 = jax.tree.map(lambda x: x.astype(jnp.float32), p64)
    q, qd, qdd = states(7, 20)
    f32 = [x.astype(np.float32) for x in (q, qd, qdd)]
    for fast, reference, args in ((inverse_ne, inverse, (q, qd, qdd)), (masses_ne, masses, (q,)),
                                  (regressor_ne, regressor, (q, qd, qdd))):
        got = fast(p32, *f32[:len(args)])
        assert got.dtype == jnp.float32
        np.testing.assert_allclose(got, reference(p64, *args), rtol=1e-4, atol=1e-4)
    tau = inverse(p64, q, qd, qdd)
    qdd32 = forward_ne(p32, f32[0], f32[1], tau.astype(np.float32))
    assert qdd32.dtype == jnp.float32
    np.testing.assert_allclose(qdd32, qdd, rtol=1e-2, atol=1e-2)


def test_fast_forward_dynamics_flags_gimbal_lock():
    p = jaxleg.LegParams.default()
    q = jnp.array([0.1, -jnp.pi / 2, 0.2, 0.3])
    assert np.all(np.isnan(jax.jit(jaxleg.forward_dynamics_ne)(p, q, jnp.zeros(4), jnp.ones(4))))
