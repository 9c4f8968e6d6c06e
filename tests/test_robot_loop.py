"""The adaptive loop on any robot (``Robot.params``): its plant against MuJoCo C's RK4, computed torque with RLS
identifying its base parameters, the excitation within its joint limits, refusals."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import jaxleg
from test_robot import _model, _states


def _mujoco_steps(model, q, qd, tau, steps: int):
    model.opt.integrator, model.opt.timestep = mujoco.mjtIntegrator.mjINT_RK4, 1e-3
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:], data.qfrc_applied[:] = q, qd, tau
    for _ in range(steps):
        mujoco.mj_step(model, data)
    return data.qpos.copy(), data.qvel.copy()


@pytest.mark.parametrize("name", ["branched", "ur5"])
def test_the_robot_plant_is_mujoco_c_s_rk4(name):
    """One 10 ms control period of 1 ms RK4 steps under a held torque, with and without joint damping and
    armature (MuJoCo's dof_damping and dof_armature, passive damping on)."""
    robot, model = _model(name)
    p = robot.params(jnp.float64)
    (q,), (qd,), (tau,) = _states(robot, 1, seed=4)
    for damping, armature in ((0.0, 0.0), (0.3, 0.02)):
        model.dof_damping[:], model.dof_armature[:] = damping, armature
        model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_DAMPER)
        q_mj, qd_mj = _mujoco_steps(model, q, qd, tau, 10)
        effects = jaxleg.PlantEffects.none(jnp.float64, robot.nv, damping=damping, armature=armature)
        (q1, qd1), _ = jaxleg.jax_plant(p, 1e-3, 10, effects=effects).step((jnp.asarray(q), jnp.asarray(qd)),
                                                                            jnp.asarray(tau))
        assert np.max(np.abs(np.asarray(q1) - q_mj)) <= 1e-12
        assert np.max(np.abs(np.asarray(qd1) - qd_mj)) <= 1e-12 * max(1.0, np.max(np.abs(qd_mj)))


def _perturbed(robot, dtype=jnp.float64):
    """The robot's plant with each body's mass 20 % up and its first moment 10 % up (still physical)."""
    pi = robot.inertials(dtype)
    return robot.params(dtype, pi.at[:, 0].multiply(1.2).at[:, 1:4].multiply(1.1))


def _run(name: str, params: str, n_steps: int, dtype=jnp.float64, *, p0=1e4, effects=None, **config):
    """(robot, the log of its closed loop): the perturbed plant, the file's model, the default excitation, ideal
    sensing; config: other LoopConfig fields, effects: the plant's (PlantEffects of the robot's joints)."""
    robot, _ = _model(name)
    config = jaxleg.LoopConfig(params=params, n_steps=n_steps, **config).validate()
    settings = jaxleg.LoopSettings.default(dtype, joints=robot.nv, p0=p0,
                                           **({} if effects is None else {"effects": effects}))
    reference = jaxleg.robot.default_excitation(robot, dtype=dtype)
    return robot, jaxleg.rollout(config, _perturbed(robot, dtype), robot.params(dtype), reference, settings,
                                 jax.random.key(0))


def test_computed_torque_with_rls_identifies_a_robot_and_tracks():
    """On a tree with a slide and a branch (5 joints, 3 bodies, 30 inertial parameters): every base parameter,
    from over 5 % off to below 1e-5 within 4 s, tracking to a few mrad under the 100 Hz hold. The loop's truth
    is the plant's combine(pi): the least-squares fit over the fixed states is exact, as every torque is one of
    the base parameters. (The inertial parametrisation on a robot: the leg built as one, below.)"""
    robot, log = _run("branched", "base", 400)
    base = jaxleg.robot.base_parameters(robot, jax.random.key(0), dtype=jnp.float64)
    assert log.theta_hat.shape == (400, base.rank) and log.q.shape == (400, robot.nv)
    assert float(log.rel_error[0]) > 0.05 and float(log.rel_error[-1]) <= 1e-5
    assert not bool(log.diverged[-1])
    assert float(np.sqrt(np.mean((np.asarray(log.q) - np.asarray(log.q_ref))[-100:] ** 2))) < 5e-3
    np.testing.assert_allclose(log.theta_true[0], base.combine(_perturbed(robot).pi), rtol=1e-9, atol=1e-12)


@pytest.mark.slow  # 50 s to compile: a 6-joint arm
def test_computed_torque_with_rls_identifies_the_ur5():
    robot, log = _run("ur5", "base", 500)
    assert float(log.rel_error[0]) > 0.05 and float(log.rel_error[-1]) <= 1e-6 and not bool(log.diverged[-1])


def test_float32_runs_the_robot_loop():
    _, log = _run("branched", "base", 200, jnp.float32)
    assert log.theta_hat.dtype == jnp.float32 and not bool(log.diverged[-1])
    assert float(log.rel_error[-1]) < 1e-3


@pytest.mark.parametrize("name", ["panda", "branched"])
def test_the_default_excitation_moves_every_joint_within_its_limits(name):
    robot, _ = _model(name)
    ref = jaxleg.robot.default_excitation(robot, dtype=jnp.float64)
    q = np.asarray(jax.vmap(lambda t: ref(t).q)(jnp.linspace(0.0, 2.0, 401)))
    lower, upper = np.asarray(ref.lower), np.asarray(ref.upper)
    assert np.all(q >= lower) and np.all(q <= upper)
    hinge = np.array(robot.joint_types) == "hinge"
    reach = np.minimum(0.25 * (upper - lower), np.where(hinge, 0.5, 0.1))  # half the half range, 0.5 rad, 0.1 m
    assert np.all(np.abs(q - np.asarray(ref.center)) <= reach * (1 + 1e-12))
    assert np.all(np.ptp(q, axis=0) > 0.5 * reach)  # every joint moves
    for j, (lo, hi) in enumerate(robot.joint_ranges):
        if np.isfinite(lo):
            assert (lower[j], upper[j]) == (lo, hi)


def test_a_robot_refuses_the_leg_s_com_parametrisation_and_mjx_warp():
    robot, _ = _model("branched")
    with pytest.raises(ValueError, match="params = 'com' for the robot 'branched'"):
        jaxleg.make_model("com", robot.params(jnp.float64))
    with pytest.raises(ValueError, match="LoopConfig.params = 'com' for the robot 'branched'"):
        jaxleg.make_setup(jaxleg.LoopConfig(params="com"), robot.params(jnp.float64))
    with pytest.raises(ValueError, match="impl = 'warp' for the robot 'branched'"):
        jaxleg.mjx_base_model(robot.params(jnp.float64), jaxleg.LoopConfig(params="base", plant="mjx"), impl="warp")


# Every controller with an estimator it takes (computed torque with RLS: above), and the adaptation gain p0.
_LAWS = {"paper": ("ctc-paper", "rls", "base", 1e6), "pd": ("pd-gravity", "gradient", "base", 1.0),
         "slotine-li": ("slotine-li", "slotine-li", "base", 0.02),
         "composite": ("slotine-li", "composite", "base", 1.0), "physical": ("ctc", "rls-physical", "inertial", 1.0)}


def _law_run(controller, estimator, params, p0, n_steps=300):
    _, log = _run("branched", params, n_steps, p0=p0, controller=controller, estimator=estimator)
    tracking = float(np.max(np.abs(np.asarray(log.q - log.q_ref)[-100:])))  # rad or m, over the last second
    return log, np.asarray(log.rel_error), tracking


@pytest.mark.parametrize("law", [law if law in ("composite", "physical") else pytest.param(law, marks=pytest.mark.slow)
                                 for law in _LAWS])  # 20 to 40 s each; the slow ones run with -m slow
def test_every_controller_and_estimator_runs_a_robot(law):
    """On the branched tree, its plant's masses 20 % and first moments 10 % off, ideal sensing, 3 s. Computed
    torque with the physically consistent estimator and Slotine-Li with the composite law track to a few cm or
    centiradians and at least halve the identifiable error, every physically consistent estimate a physical
    robot; PD + gravity with the gradient law tracks loosely (no feed-forward) and learns slowly; Slotine-Li's
    own law learns slowly too. The two tracking laws' gains are not the leg's: at the leg's defaults (0.5, and a
    1e6 prior for the composite law) they diverge here. The paper's form diverges, as on the leg (it has no
    feedback: docs, closed loop). Divergence is flagged per arm."""
    controller, estimator, params, p0 = _LAWS[law]
    log, error, tracking = _law_run(controller, estimator, params, p0)
    diverged = bool(log.diverged[-1])
    if law == "paper":
        assert diverged and np.all(np.isfinite(np.asarray(log.theta_hat)))
        return
    assert not diverged
    if law in ("physical", "composite"):
        assert error[-1] <= 0.5 * error[0] and tracking < 0.05, (error[0], error[-1], tracking)
    else:
        assert error[-1] < error[0] and tracking < (0.05 if law == "slotine-li" else 1.0), (error[-1], tracking)
    if law == "physical":
        assert bool(np.all(jax.vmap(jaxleg.is_physical)(log.theta_hat)))
    if law in ("slotine-li", "composite"):  # the same program at the leg's default gain
        assert bool(_law_run(controller, estimator, params, jaxleg.DEFAULT_P0[estimator])[0].diverged[-1])


def test_friction_columns_and_the_filtered_regressor_identify_a_robot_s_joint_friction():
    """The plant's per-joint viscous damping, Coulomb friction and torque-sensor bias, estimated in friction
    columns from the filtered regressor (no acceleration measured), 6 s: every joint's Coulomb friction within 5 %
    and each hinge's damping within 3 % of the plant's; the slide's damping (it moves at a few cm/s) and the offsets
    are still further off, though each nearer the plant's than the nominal 0; the base parameters' error below a
    quarter of the start's. The last hinge's Coulomb estimate moves with the order XLA rounds in, float64 as it is:
    1.8 % off the plant's before the mass matrix's column transport was left to XLA's fusion (2026-12-24), 3.0 to
    3.5 % after, in a standalone run and under pytest."""
    robot, _ = _model("branched")
    nv, hinge = robot.nv, np.array(robot.joint_types) == "hinge"
    effects = jaxleg.PlantEffects.none(jnp.float64, nv, damping=0.3, friction=0.2, sensor_bias=0.1)
    _, log = _run("branched", "base", 600, effects=effects, accel="filtered", friction_columns=True)
    n = log.theta_hat.shape[-1] - 3 * nv
    truth = np.repeat([0.3, 0.2, 0.1], nv)
    np.testing.assert_allclose(log.theta_true[-1, n:], truth, rtol=1e-12)
    damping, coulomb, offset = np.asarray(log.theta_hat[-1, n:]).reshape(3, nv)
    np.testing.assert_allclose(coulomb, 0.2, rtol=0.05)
    np.testing.assert_allclose(damping[hinge], 0.3, rtol=0.03)
    assert np.all(np.abs(damping[~hinge] - 0.3) < 0.3) and np.all(np.abs(offset - 0.1) < 0.1)
    assert np.all(np.abs(damping[~hinge] - 0.3) > 0.03 * 0.3) and np.max(np.abs(offset - 0.1)) > 0.03 * 0.1
    assert float(log.rel_error[-1]) < 0.25 * float(log.rel_error[0])


def test_scaled_inertials_are_the_leg_s_with_scaled_mass_com_and_inertia():
    """Against the leg's own construction: inertial_parameters of a LegParams whose masses, CoMs and inertias
    about the CoM are scaled; and they stay physical."""
    from helpers import random_leg
    p = random_leg(5)
    pi = jaxleg.inertial_parameters(p).reshape(2, 10)
    scaled = jaxleg.robot.scaled_inertials(pi, mass=1.3, com=0.8, inertia=1.1)
    expected = jaxleg.inertial_parameters(p.replace(mass=p.mass * 1.3, com=p.com * 0.8, inertia=p.inertia * 1.1))
    np.testing.assert_allclose(scaled.ravel(), expected, rtol=1e-12, atol=1e-15)
    assert bool(jaxleg.is_physical(scaled.ravel()))


def test_the_leg_built_as_a_robot_runs_the_loop_of_the_leg():
    """The paper's leg as Robot.leg(p) through the generic tree: the same closed loop as the leg's own fast path
    (the inertial parametrisation, computed torque with RLS), step for step, to rounding."""
    p_nom = jaxleg.LegParams.default()
    p_true = p_nom.replace(com=p_nom.com.at[:, 2].multiply(1.2))
    robot = jaxleg.Robot.leg(p_nom)
    as_robot = lambda p: robot.params(jnp.float64, jaxleg.inertial_parameters(p).reshape(2, 10))
    config = jaxleg.LoopConfig(params="inertial", n_steps=100).validate()
    settings = jaxleg.LoopSettings.default(jnp.float64, p0=1e4)
    reference = jaxleg.default_multisine(dtype=jnp.float64)
    leg = jaxleg.rollout(config, p_true, p_nom, reference, settings, jax.random.key(0))
    tree = jaxleg.rollout(config, as_robot(p_true), as_robot(p_nom), reference, settings, jax.random.key(0))
    np.testing.assert_allclose(tree.q, leg.q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(tree.theta_hat, leg.theta_hat, rtol=0, atol=1e-6 * float(np.max(np.abs(leg.theta_hat))))
    np.testing.assert_allclose(tree.rel_error, leg.rel_error, rtol=1e-5, atol=1e-12)


def test_the_mjx_plant_of_a_robot_is_its_dynamics_and_mujoco_s_constants():
    """Per-arm MJX models of perturbed branched trees: MJX's forward acceleration is the robot's forward dynamics,
    the derived constants are those MuJoCo's compiler gives the exported arm (the closed loop: below)."""
    from mujoco import mjx
    robot, _ = _model("branched")
    arms = jaxleg.perturb(jax.random.key(5), robot.params(jnp.float64), 4, com_spread=0.2, mass_spread=0.3,
                          inertia_spread=0.3)
    base = jaxleg.mjx_base_model(robot.params(jnp.float64), jaxleg.LoopConfig(params="base", plant="mjx"))
    effects = jaxleg.PlantEffects.none(jnp.float64, robot.nv, damping=0.2, armature=0.03)
    models = jax.vmap(jaxleg.mjx.leg_model, (None, 0, None))(base, arms, effects)
    (q, qd, tau) = _states(robot, 4, seed=6)
    data = mjx.make_data(base)
    qacc = jax.vmap(lambda m, q, qd, t: mjx.forward(m, data.replace(qpos=q, qvel=qd, ctrl=t)).qacc)(models, q, qd, tau)
    want = jax.vmap(lambda p, q, qd, t: jnp.linalg.solve(
        jaxleg.robot.mass_matrix(robot, p.pi, q) + jnp.diag(effects.armature),
        t - effects.damping * qd - jaxleg.robot.bias_torque(robot, p.pi, q, qd)))(arms, q, qd, tau)
    np.testing.assert_allclose(qacc, want, rtol=1e-9, atol=1e-9)
    compiled = mujoco.MjModel.from_xml_string(jaxleg.robot.robot_mjcf(robot, arms.pi[1]))
    compiled.dof_damping[:], compiled.dof_armature[:] = effects.damping, effects.armature
    mujoco.mj_setConst(compiled, mujoco.MjData(compiled))
    for field in ("body_mass", "body_ipos", "body_subtreemass", "dof_M0", "dof_invweight0"):
        np.testing.assert_allclose(getattr(models, field)[1], getattr(compiled, field), rtol=1e-10, atol=1e-14,
                                   err_msg=field)


@pytest.mark.slow  # two closed loops compiled (a minute); the leg's MJX closed loop is in the fast suite
def test_the_closed_loop_of_a_robot_on_the_mjx_plant_follows_the_jax_plant():
    """With damping and armature and a payload grasped mid-run (MJX switches models)."""
    robot, _ = _model("branched")
    arms = jaxleg.perturb(jax.random.key(5), robot.params(jnp.float64), 4, com_spread=0.2, mass_spread=0.3,
                          inertia_spread=0.3)
    config = jaxleg.LoopConfig(params="base", n_steps=60, plant="mjx")
    base = jaxleg.mjx_base_model(robot.params(jnp.float64), config)
    effects = jaxleg.PlantEffects.none(jnp.float64, robot.nv, damping=0.2, armature=0.03)
    settings = jaxleg.LoopSettings.default(jnp.float64, joints=robot.nv, p0=1e4, effects=effects, payload_mass=0.4,
                                           payload_time=0.3)
    reference, key = jaxleg.robot.default_excitation(robot, dtype=jnp.float64), jax.random.key(0)
    p_nom, arm = robot.params(jnp.float64), jax.tree.map(lambda x: x[0], arms)
    on_jax = jaxleg.rollout(config._replace(plant="jax"), arm, p_nom, reference, settings, key)
    on_mjx = jaxleg.rollout(config, arm, p_nom, reference, settings, key, mjx_model=base)
    np.testing.assert_allclose(on_mjx.q, on_jax.q, atol=1e-9)
    np.testing.assert_allclose(on_mjx.theta_hat, on_jax.theta_hat, rtol=1e-7, atol=1e-9)
    assert not np.allclose(on_jax.theta_true[0], on_jax.theta_true[-1])  # the grasp changed the plant


def test_perturbed_robots_are_physical_within_their_spreads_and_the_same_in_both_dtypes():
    robot, _ = _model("panda")
    nominal = robot.params(jnp.float64)
    draw = lambda dtype: jaxleg.perturb(jax.random.key(3), robot.params(dtype), 32, com_spread=0.2, mass_spread=0.3,
                                        inertia_spread=0.4)
    legs = draw(jnp.float64)
    assert legs.batch_shape == (32,) and legs.robot == robot
    assert all(bool(jaxleg.is_physical(pi.ravel())) for pi in legs.pi)
    ratio = np.asarray(legs.pi[..., 0] / nominal.pi[:, 0])
    assert 0.7 <= ratio.min() and ratio.max() <= 1.3 and np.ptp(ratio) > 0.3  # each body's mass within +-30 %
    nominal_com = np.asarray(nominal.pi[:, 1:4] / nominal.pi[:, :1])
    offset = np.abs(nominal_com) > 1e-9  # the CoM's components off the frame's origin
    com = (np.asarray(legs.pi[..., 1:4] / legs.pi[..., :1])[:, offset] / nominal_com[offset])
    assert 0.8 - 1e-9 <= com.min() and com.max() <= 1.2 + 1e-9  # each CoM scaled within +-20 %
    np.testing.assert_allclose(draw(jnp.float32).pi, legs.pi, rtol=1e-5, atol=1e-7)


def test_a_monte_carlo_of_perturbed_robots_and_its_folder_names_the_robot(tmp_path):
    """Four branched trees, masses, CoMs and inertias +-20 %, ideal sensing: every leg converges on every
    direction; the folder pins the robot's structure, and refuses another robot's run."""
    from jaxleg import montecarlo
    robot, _ = _model("branched")
    loop = jaxleg.LoopConfig(params="base", n_steps=200)
    config = montecarlo.MonteCarloConfig.make(loop, legs=4, spread=0.2, tol=0.05, chunk=2, seed=3, hold=50,
                                              mass_spread=0.2, inertia_spread=0.2)
    settings = jaxleg.LoopSettings.default(jnp.float64, joints=robot.nv, p0=1e4)
    reference = jaxleg.robot.default_excitation(robot, dtype=jnp.float64)
    stats, timing = montecarlo.run_monte_carlo(config, robot.params(jnp.float64), reference, settings, tmp_path,
                                               progress=False)
    summary = montecarlo.summarise(stats, config, settings, timing, {}, montecarlo.read_well_determined(tmp_path),
                                   robot.params(jnp.float64))
    assert summary["legs"] == 4 and summary["converged_all_directions"] == 4 and summary["diverged"] == 0
    assert summary["first_moment_error_kg_m"] == {} and summary["com_distance_readout"] is None
    assert "first-moment error" not in montecarlo.format_summary(summary)
    pinned = __import__("json").loads((tmp_path / "config.json").read_text())
    assert pinned["robot"] == {"name": "branched", "digest": robot.digest()}
    other = robot.__class__(**{**robot.__dict__, "gravity": (0.0, 0.0, -9.7)})  # the same tree, other gravity
    assert other.digest() != robot.digest()
    with pytest.raises(montecarlo.FolderError, match="robot.digest"):
        montecarlo.run_monte_carlo(config, other.params(jnp.float64), reference, settings, tmp_path, progress=False)


@pytest.mark.slow  # two Panda loops, ~35 s of compile each
def test_pd_gravity_on_the_mass_matrix_holds_the_panda_where_gains_on_its_diagonal_diverge():
    """As tests/test_closed_loop.py's for the leg, on the Panda in ideal sensing (its plant 20 % off in its masses,
    10 % in its first moments), 3 s: its first and third joints, nearly aligned at the excitation's start, feel
    under 1/30 of their diagonal inertia, and constant gains on the diagonal diverge; the default holds."""
    from test_closed_loop import _pd_gravity_run
    robot, _ = _model("panda")
    config = jaxleg.LoopConfig(params="base", controller="pd-gravity", n_steps=300).validate()
    settings = jaxleg.LoopSettings.default(jnp.float64, joints=robot.nv)
    reference = jaxleg.robot.default_excitation(robot, dtype=jnp.float64)
    p_nom = robot.params(jnp.float64)
    m = np.asarray(jaxleg.mass_matrix_ne(p_nom, reference(0.0).q))
    assert np.all((np.diagonal(m) * np.diagonal(np.linalg.inv(m)))[[0, 2]] > 30)  # docs/closed-loop.md
    runs = {name: _pd_gravity_run(p_nom, _perturbed(robot), reference, settings, config, inertia)
            for name, inertia in (("default", None), ("diagonal", jnp.asarray(np.diagonal(m))))}
    assert bool(runs["diagonal"].diverged[-1]) and not bool(runs["default"].diverged[-1])
