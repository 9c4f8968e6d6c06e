"""The MJX plant: per-leg models whose dynamics are those of their LegParams."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import jaxleg
from helpers import random_leg, states

RTOL = 1e-8  # float64, relative to the acceleration's size (the bound)
P_NOM = jaxleg.LegParams.default()


def _batch(legs):
    return jax.tree.map(lambda *x: jnp.stack(x), *legs)


@pytest.fixture(scope="module")
def base():
    return jaxleg.mjx_base_model(P_NOM, jaxleg.LoopConfig())


def test_perturbed_legs_are_physical_and_spread_as_asked():
    legs = jaxleg.perturb(jax.random.key(0), P_NOM, 512, com_spread=0.3, mass_spread=0.2, inertia_spread=0.2)
    assert legs.batch_shape == (512,)
    jaxleg.LegParams(**legs._asdict())  # concrete construction validates every leg
    ratio = np.asarray(legs.com[:, :, 2] / P_NOM.com[:, 2])
    assert 0.69 < ratio.min() < 0.75 and 1.25 < ratio.max() < 1.31
    np.testing.assert_array_equal(legs.upper_length, P_NOM.upper_length)
    again = jaxleg.perturb(jax.random.key(0), P_NOM, 512, com_spread=0.3, mass_spread=0.2, inertia_spread=0.2)
    np.testing.assert_array_equal(legs.com, again.com)  # reproducible from the key
    with pytest.raises(ValueError, match="distribution"):
        jaxleg.perturb(jax.random.key(0), P_NOM, 4, distribution="cauchy")


def test_mjx_acceleration_matches_forward_dynamics_per_perturbed_leg(base):
    legs = jaxleg.perturb(jax.random.key(1), P_NOM, 8, com_spread=0.3, mass_spread=0.3, inertia_spread=0.3)
    legs = jaxleg._params.replace_unchecked(legs, upper_length=jnp.linspace(0.3, 0.5, 8))
    q, qd, _ = states(3, 8)
    tau = np.random.default_rng(0).uniform(-15, 15, (8, 4))
    models = jax.vmap(jaxleg.mjx.leg_model, (None, 0))(base, legs)
    data = mjx.make_data(base)
    qacc = jax.jit(jax.vmap(lambda m, q, qd, t: mjx.forward(m, data.replace(qpos=q, qvel=qd, ctrl=t)).qacc))(
        models, q, qd, tau)
    ref = jax.vmap(jaxleg.forward_dynamics)(legs, q, qd, tau)
    scale = np.abs(np.asarray(ref)).max(axis=1, keepdims=True)
    assert np.all(np.abs(np.asarray(qacc) - np.asarray(ref)) <= RTOL * scale)


def test_derived_constants_match_mujocos_own_compiler(base):
    leg = random_leg(2).replace(upper_length=P_NOM.upper_length, lower_length=P_NOM.lower_length)
    ours = jaxleg.mjx.leg_model(base, leg)
    compiled = mujoco.MjModel.from_xml_string(jaxleg.mjx.to_mjcf(leg))
    for field in ("body_mass", "body_ipos", "body_subtreemass", "dof_M0", "dof_invweight0"):
        np.testing.assert_allclose(getattr(ours, field), getattr(compiled, field), rtol=1e-10, atol=1e-14,
                                   err_msg=field)


def _effects(seed):
    rng = np.random.default_rng(seed)
    return jaxleg.PlantEffects.none(damping=rng.uniform(0.1, 2.0, 4), friction=rng.uniform(0.1, 2.0, 4),
                                    armature=rng.uniform(0.01, 0.2, 4), sensor_bias=rng.uniform(-1, 1, 4),
                                    friction_velocity=0.05)


@pytest.mark.parametrize("integrator", ["rk4", "euler"])
def test_plant_effects_match_mujoco_c_per_step(integrator):
    """One plant step with damping, armature and held Coulomb friction against mj_step."""
    leg, effects = random_leg(4), _effects(4)
    q, qd, _ = states(5, 20)
    tau = np.random.default_rng(1).uniform(-10, 10, (20, 4))
    mj = mujoco.MjModel.from_xml_string(jaxleg.mjx.to_mjcf(leg, integrator={"rk4": "RK4", "euler": "Euler"}[integrator]))
    mj.dof_damping[:] = effects.damping
    mj.dof_armature[:] = effects.armature
    data = mujoco.MjData(mj)
    step = jax.jit(jax.vmap(lambda q, qd, t: jaxleg.plant_step(leg, q, qd, t, mj.opt.timestep, integrator, effects)))
    q1, qd1, qdd0 = map(np.asarray, step(q, qd, tau))
    for i in range(len(q)):
        data.qpos[:], data.qvel[:], data.ctrl[:] = q[i], qd[i], tau[i]
        data.qfrc_applied[:] = -np.asarray(effects.friction_torque(qd[i]))
        mujoco.mj_forward(mj, data)
        np.testing.assert_allclose(qdd0[i], data.qacc, rtol=1e-9, atol=1e-9)
        mujoco.mj_step(mj, data)
        np.testing.assert_allclose(q1[i], data.qpos, rtol=1e-11, atol=1e-12)
        np.testing.assert_allclose(qd1[i], data.qvel, rtol=1e-10, atol=1e-10)


def test_mjx_model_with_effects_and_payload_matches_mujocos_constants_and_the_jax_plant(base):
    leg, effects = random_leg(6).replace(lower_length=P_NOM.lower_length), _effects(6)
    ours = jaxleg.mjx.leg_model(base, leg, effects)
    compiled = mujoco.MjModel.from_xml_string(jaxleg.mjx.to_mjcf(leg))
    compiled.dof_damping[:], compiled.dof_armature[:] = effects.damping, effects.armature
    mujoco.mj_setConst(compiled, mujoco.MjData(compiled))
    for field in ("dof_M0", "dof_invweight0", "dof_damping", "dof_armature"):
        np.testing.assert_allclose(getattr(ours, field), getattr(compiled, field), rtol=1e-10, err_msg=field)

    # the closed loop on both plants, with the effects and a payload grasped at 1 s (MJX switches models)
    config = jaxleg.LoopConfig(n_steps=200)
    settings = jaxleg.LoopSettings.default(p0=1e4, effects=effects, payload_mass=0.5, payload_time=1.0)
    ref, key = jaxleg.default_multisine(), jax.random.key(0)
    on_jax = jaxleg.rollout(config, leg, P_NOM, ref, settings, key)
    on_mjx = jaxleg.rollout(config._replace(plant="mjx"), leg, P_NOM, ref, settings, key, mjx_model=base)
    np.testing.assert_allclose(on_mjx.q, on_jax.q, atol=1e-9)
    np.testing.assert_allclose(on_mjx.theta_hat, on_jax.theta_hat, rtol=1e-7, atol=1e-9)
    assert not np.allclose(on_jax.theta_true[0], on_jax.theta_true[-1])  # the grasp changed the plant
    clean = jaxleg.rollout(config, leg, P_NOM, ref, settings._replace(effects=jaxleg.PlantEffects.none()), key)
    assert np.abs(np.asarray(clean.q) - np.asarray(on_jax.q)).max() > 1e-3  # the effects act
    with pytest.raises(ValueError, match="mjx_model"):
        jaxleg.rollout(config._replace(plant="mjx"), leg, P_NOM, ref, settings, key)


@pytest.mark.slow  # 76 s, MJX's compile; the closed loop on both plants is compared above at every step
def test_both_plants_step_one_control_period_alike(base):
    """The one plant interface: jaxleg's RK4 and MJX's, 10 substeps of 1 ms under one held torque."""
    from mujoco import mjx
    config = jaxleg.LoopConfig()
    leg = P_NOM.replace(com=P_NOM.com.at[:, 2].multiply(0.8))
    state = (jnp.array([0.2, -0.4, 0.3, 0.9]), jnp.array([0.5, -0.2, 0.1, 0.3]))
    tau = jnp.array([0.3, 2.0, -0.5, 1.0])
    plants = (jaxleg.jax_plant(leg, config.plant_dt, config.substeps),
              jaxleg.mjx.mjx_plant(jaxleg.mjx.leg_model(base, leg), mjx.make_data(base), config.substeps))
    (q_a, qd_a), qdd_a = jax.jit(plants[0].step)(state, tau)
    (q_b, qd_b), qdd_b = jax.jit(plants[1].step)(state, tau)
    assert float(jnp.max(jnp.abs(q_a - state[0]))) > 1e-3  # it moved
    np.testing.assert_allclose(q_a, q_b, atol=1e-10)
    np.testing.assert_allclose(qd_a, qd_b, atol=1e-8)
    np.testing.assert_allclose(qdd_a, qdd_b, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(qdd_a, jaxleg.forward_dynamics(leg, *state, tau), rtol=1e-8)  # at the start


def test_an_unknown_mjx_implementation_is_refused_by_name():
    with pytest.raises(ValueError, match=r"impl = 'cuda'; expected one of \('jax', 'warp'\)"):
        jaxleg.mjx_base_model(P_NOM, jaxleg.LoopConfig(), impl="cuda")


def test_the_closed_loop_on_mjx_warp_follows_the_jax_plant_per_leg():
    """MJX's Warp implementation (float32) as the plant, vmapped over legs of their own inertials."""
    pytest.importorskip("warp", reason="MJX's Warp implementation needs warp-lang (mujoco-mjx[warp])")
    f32 = lambda tree: jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), tree)
    p_nom = f32(P_NOM)
    legs = jaxleg.perturb(jax.random.key(3), p_nom, 3, com_spread=0.3, mass_spread=0.3, inertia_spread=0.3)
    config = jaxleg.LoopConfig(n_steps=20)
    settings = jaxleg.LoopSettings.default(jnp.float32, p0=1e4)
    ref, keys = jaxleg.default_multisine(dtype=jnp.float32), jax.random.split(jax.random.key(0), 3)
    warp = jaxleg.mjx_base_model(p_nom, config, impl="warp")
    run = lambda config, base: jax.jit(jax.vmap(lambda p, k: jaxleg.rollout(config, p, p_nom, ref, settings, k,
                                                                            mjx_model=base)))(legs, keys)
    on_warp, on_jax = run(config._replace(plant="mjx"), warp), run(config, None)
    assert on_warp.q.dtype == jnp.float32
    np.testing.assert_allclose(on_warp.q, on_jax.q, atol=2e-5)
    assert np.abs(np.asarray(on_jax.q[0] - on_jax.q[1])).max() > 1e-4  # the legs differ, and each is followed
