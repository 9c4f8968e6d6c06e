"""Any robot from MJCF or URDF against independent oracles: MuJoCo C (mj_fullM, mj_inverse with passive forces and
constraints off) and Pinocchio (crba, rnea, computeJointTorqueRegressor, the dynamic parameters), on models nobody
here wrote (the Franka Panda, the UR5 and the Solo12 of example-robot-data) and on the paper's leg."""

import sysconfig
import xml.etree.ElementTree as ET
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import jaxleg
import leg_scalar
from helpers import random_leg
from jaxleg import robot as rb
from jaxleg._robot import leg_tree

ROBOTS = Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
URDFS = {"panda": "panda_description/urdf/panda.urdf", "ur5": "ur_description/urdf/ur5_robot.urdf",
         "solo12": "solo_description/robots/solo12.urdf"}
# A tree that exercises what the URDFs do not: three hinges in one body about an offset anchor, a slide,
# a branch, and a body welded to a moving one (its inertia joins its parent's).
BRANCHED = """<mujoco model="branched"><compiler angle="radian" autolimits="true"/><option gravity="0.3 -0.2 -9.81"/>
<worldbody><body name="a" pos="0.1 0 0.2" quat="0.9 0.1 0.3 0.2">
  <inertial pos="0.02 0.01 0.1" mass="2" fullinertia="0.03 0.025 0.015 0.001 0.002 0.003"/>
  <joint name="a1" type="hinge" axis="0 0 1"/><joint name="a2" type="hinge" axis="0 1 0" pos="0.05 0 0"/>
  <joint name="a3" type="hinge" axis="1 0 0" range="-1 1"/>
  <body name="b" pos="0 0 0.3"><inertial pos="0 0.01 0.1" mass="1" diaginertia="0.01 0.012 0.003"/>
    <joint name="b" type="slide" axis="0 0.6 0.8" range="-0.2 0.2"/>
    <body name="welded" pos="0.1 0 0.2" quat="0.7 0.7 0 0"><inertial pos="0 0 0.05" mass="0.5"
      diaginertia="0.002 0.002 0.001"/></body></body>
  <body name="c" pos="0 0.1 0.1"><inertial pos="0 0 0.05" mass="0.7" diaginertia="0.004 0.003 0.002"/>
    <joint name="c" type="hinge" axis="0.6 0 0.8" range="-2 2"/></body></body></worldbody></mujoco>"""


def _model(name: str):
    """(Robot, its MuJoCo model with passive forces and constraints off)."""
    if name == "leg":
        model = mujoco.MjModel.from_xml_string(jaxleg.mjx.to_mjcf(jaxleg.LegParams.default()))
    elif name == "branched":
        model = mujoco.MjModel.from_xml_string(BRANCHED)
    else:
        root = ET.parse(ROBOTS / URDFS[name]).getroot()
        for parent in root.iter():
            for child in [c for c in parent if c.tag in ("visual", "collision", "mimic")]:
                parent.remove(child)
        model = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
    if name in URDFS:
        robot = rb.Robot.from_file(ROBOTS / URDFS[name])
    else:
        robot = rb.Robot.leg() if name == "leg" else rb.Robot.from_mujoco(model, name)
    off = mujoco.mjtDisableBit
    model.opt.disableflags |= off.mjDSBL_SPRING | off.mjDSBL_DAMPER | off.mjDSBL_CONSTRAINT
    return robot, model


def _states(robot, n: int, seed: int = 0):
    return [np.asarray(x) for x in rb.random_states(robot, jax.random.key(seed), n, jnp.float64)]


def _relative(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a) - b)) / np.max(np.abs(b)))


@pytest.mark.parametrize("name", ["panda", "ur5", "solo12", "leg", "branched"])
def test_mass_matrix_and_torque_are_mujoco_c_s(name):
    robot, model = _model(name)
    data, pi = mujoco.MjData(model), robot.inertials(jnp.float64)
    assert robot.nv == model.nv
    tau_of = jax.jit(rb.inverse_dynamics, static_argnums=0)
    mass_of = jax.jit(rb.mass_matrix, static_argnums=0)
    for q, qd, qdd in zip(*_states(robot, 5)):
        data.qpos[:], data.qvel[:], data.qacc[:] = q, qd, qdd
        mujoco.mj_inverse(model, data)
        full = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, full) if not hasattr(data, "qM") else mujoco.mj_fullM(model, full, data.qM)
        assert _relative(tau_of(robot, pi, q, qd, qdd), data.qfrc_inverse) <= 1e-9
        assert _relative(mass_of(robot, pi, q), full) <= 1e-9


@pytest.mark.parametrize("name", ["panda", "solo12", "branched"])
def test_the_exported_mjcf_is_the_file_s_robot(name):
    """``robot_mjcf`` compiled by MuJoCo: the file's M and tau (MuJoCo C both), bodies and dofs in the robot's
    order; another robot's inertials as asked."""
    robot, model = _model(name)
    mine = mujoco.MjModel.from_xml_string(rb.robot_mjcf(robot))
    names = [mujoco.mj_id2name(mine, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(1, mine.nbody)]
    assert names == list(robot.body_names)
    order = [int(model.jnt_dofadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)]) for j in robot.joint_names]
    for q, qd, qdd in zip(*_states(robot, 3, seed=1)):
        sides = []
        for m, index in ((model, order), (mine, list(range(robot.nv)))):
            data, full = mujoco.MjData(m), np.zeros((m.nv, m.nv))
            data.qpos[index], data.qvel[index], data.qacc[index] = q, qd, qdd
            mujoco.mj_inverse(m, data)
            mujoco.mj_fullM(m, data, full) if not hasattr(data, "qM") else mujoco.mj_fullM(m, full, data.qM)
            sides.append((data.qfrc_inverse[index], full[np.ix_(index, index)]))
        assert _relative(sides[1][0], sides[0][0]) <= 1e-9 and _relative(sides[1][1], sides[0][1]) <= 1e-9
    pi = np.asarray(robot.inertials(jnp.float64)) * np.linspace(0.5, 1.5, robot.nbody)[:, None]
    again = rb.Robot.from_mujoco(mujoco.MjModel.from_xml_string(rb.robot_mjcf(robot, pi)))
    assert _relative(again.inertials(jnp.float64), pi) <= 1e-12


@pytest.fixture(scope="module")
def pinocchio():
    return pytest.importorskip("pinocchio")


@pytest.mark.parametrize("name", list(URDFS))
def test_dynamics_regressor_rank_and_inertials_are_pinocchio_s(pinocchio, name):
    pin = pinocchio
    robot = rb.Robot.from_file(ROBOTS / URDFS[name])
    model = pin.buildModelFromUrdf(str(ROBOTS / URDFS[name]))
    data, pi = model.createData(), robot.inertials(jnp.float64)
    names = list(model.names)[1:]
    assert model.nq == model.nv == robot.nv and sorted(names) == sorted(robot.joint_names)
    index = np.array([model.joints[names.index(j) + 1].idx_v for j in robot.joint_names])
    theirs = [model.inertias[names.index(robot.joint_names[robot.frames[f].joint]) + 1].toDynamicParameters()
              for f in robot.body_frames]
    assert _relative(pi, np.array(theirs)) <= 1e-9
    ours_stack, theirs_stack = [], []
    regressor, tau_of, mass_of = (jax.jit(f, static_argnums=0) for f in (
        rb.inertial_regressor, rb.inverse_dynamics, rb.mass_matrix))
    for k, (q, qd, qdd) in enumerate(zip(*_states(robot, 50))):
        qp, qdp, qddp = (np.zeros(robot.nv) for _ in range(3))
        qp[index], qdp[index], qddp[index] = q, qd, qdd
        if k < 5:
            mass = pin.crba(model, data, qp)
            mass = np.triu(mass) + np.triu(mass, 1).T
            assert _relative(mass_of(robot, pi, q), mass[np.ix_(index, index)]) <= 1e-9
            tau = pin.rnea(model, data, qp, qdp, qddp)[index]
            assert _relative(tau_of(robot, pi, q, qd, qdd), tau) <= 1e-9
        ours_stack.append(np.asarray(regressor(robot, q, qd, qdd)))
        theirs_stack.append(pin.computeJointTorqueRegressor(model, data, qp, qdp, qddp)[index])
    def rank(stack):
        s = np.linalg.svd(np.concatenate(stack), compute_uv=False)
        return int(np.sum(s >= 1e-9 * s[0]))
    base = rb.base_parameters(robot, jax.random.key(0), 50, dtype=jnp.float64)
    assert rank(ours_stack) == rank(theirs_stack) == base.rank < 10 * robot.nbody


@pytest.mark.parametrize("name", ["panda", "ur5", "solo12", "leg", "branched"])
def test_the_regrouped_base_parameters_make_every_torque(name):
    """Y[:, independent] @ combine(pi) = Y @ pi at states the basis never saw, for the file's pi and for a random
    one (the identity holds for every pi), and the orthonormal basis spans the same subspace."""
    robot, _ = _model(name)
    base = rb.base_parameters(robot, jax.random.key(0), 50, dtype=jnp.float64)
    assert len(base.independent) == base.rank and len(base.independent) + len(base.dependent) == 10 * robot.nbody
    assert base.regrouping.shape == (base.rank, 10 * robot.nbody - base.rank)
    regressor = jax.jit(rb.inertial_regressor, static_argnums=0)
    other = jax.random.normal(jax.random.key(5), (robot.nbody, 10), jnp.float64)
    for q, qd, qdd in zip(*_states(robot, 4, seed=7)):
        y = np.asarray(regressor(robot, q, qd, qdd))
        for pi in (robot.inertials(jnp.float64), other):
            kept = y[:, list(base.independent)] @ np.asarray(base.combine(pi))
            assert _relative(kept, y @ np.asarray(pi).ravel()) <= 1e-9
        projected = y - (y @ np.asarray(base.basis)) @ np.asarray(base.basis).T  # no torque outside the basis
        assert np.max(np.abs(projected)) <= 1e-9 * np.max(np.abs(y))
    assert len(base.names(robot)) == base.rank


def test_the_leg_s_base_parameters_are_its_identifiable_combinations():
    """The leg's 16 regrouped parameters (the 20 less the 4 no torque sees alone), the classical regroupings of a
    hinge about y (Khalil and Dombre: the knee's y first moment and its Izz fold into the link above) and the
    identifiable subspace of jaxleg's own analysis (Truth's projector of the "inertial" parametrisation)."""
    p = jaxleg.LegParams.default()
    robot = rb.Robot.leg(p)
    base = rb.base_parameters(robot, jax.random.key(0), 50, dtype=jnp.float64)
    names = base.names(robot)
    assert base.rank == 16 and base.dependent == (0, 10, 12, 19)  # upper.m, lower.m, lower.mcy, lower.Izz
    length = float(p.upper_length)
    assert f"upper.mcz + {length:.3g} lower.m" in names and f"upper.Iyy + {length ** 2:.3g} lower.m" in names
    assert "upper.mcy + 1 lower.mcy" in names and "lower.Ixx - 1 lower.Izz" in names
    truth = jaxleg.make_truth(jaxleg.make_model("inertial", p))
    basis = np.asarray(base.basis)
    np.testing.assert_allclose(np.asarray(truth.projector), basis @ basis.T, atol=1e-9)


@pytest.mark.parametrize("seed", [3, 8])
def test_the_leg_s_written_base_parameters_are_the_computed_regrouping(seed):
    """jaxleg.base_map (the leg's 16, written out) against the regrouping computed from Robot.leg(p)'s regressor
    on legs of other lengths and masses, and its torques those of any pi."""
    p = random_leg(seed)
    base = rb.base_parameters(rb.Robot.leg(p), jax.random.key(0), 50, dtype=jnp.float64)
    written = np.asarray(jaxleg.base_map(p))
    assert base.independent == jaxleg.BASE_COLUMNS and len(jaxleg.BASE_NAMES) == base.rank
    np.testing.assert_allclose(written[:, list(base.dependent)], base.regrouping, atol=1e-9)
    np.testing.assert_allclose(written[:, list(base.independent)], np.eye(base.rank), atol=0)
    pi = np.asarray(jax.random.normal(jax.random.key(seed), (20,), jnp.float64))
    for q, qd, qdd in zip(*_states(rb.Robot.leg(p), 3, seed=seed)):
        y = np.asarray(jaxleg.inertial_regressor_ne(p, q, qd, qdd))
        assert _relative(y[:, list(jaxleg.BASE_COLUMNS)] @ (written @ pi), y @ pi) <= 1e-9


def test_the_leg_as_a_robot_is_its_hand_written_dynamics():
    p = jaxleg.LegParams.default()
    robot, _ = _model("leg")
    pi = robot.inertials(jnp.float64)
    tau_of, mass_of, regressor_of = (jax.jit(f, static_argnums=0) for f in (
        rb.inverse_dynamics, rb.mass_matrix, rb.inertial_regressor))
    leg_tau, leg_mass, leg_regressor = map(jax.jit, (jaxleg.inverse_dynamics, jaxleg.mass_matrix,
                                                     jaxleg.inertial_regressor))
    assert robot.joint_names == jaxleg.mjx.JOINT_NAMES and robot.body_names == ("upper", "lower")
    np.testing.assert_allclose(pi.ravel(), jaxleg.inertial_parameters(p), rtol=0, atol=1e-15)
    for q, qd, qdd in zip(*_states(robot, 3, seed=1)):
        assert _relative(tau_of(robot, pi, q, qd, qdd), leg_tau(p, q, qd, qdd)) <= 1e-12
        assert _relative(mass_of(robot, pi, q), leg_mass(p, q)) <= 1e-12
        assert _relative(regressor_of(robot, q, qd, qdd), leg_regressor(p, q, qd, qdd)) <= 1e-12


@pytest.mark.parametrize("seed", [0, 1])
def test_the_leg_s_tree_is_the_robot_mujoco_compiles(seed):
    """The tree the leg's dynamics run on (``leg_tree``, written out so its length can be traced) is Robot.leg(p),
    MuJoCo's compile of the leg's MJCF: the same frames, joints and bodies."""
    p = random_leg(seed)
    compiled, written = rb.Robot.leg(p), leg_tree(p)
    assert (written.joint_names, written.body_names, written.body_frames, written.body_parents) == (
        compiled.joint_names, compiled.body_names, compiled.body_frames, compiled.body_parents)
    assert written.joint_ranges == compiled.joint_ranges
    np.testing.assert_allclose(np.asarray(written.gravity, float), compiled.gravity, rtol=0, atol=1e-15)
    for a, b in zip(written.frames, compiled.frames, strict=True):
        assert (a.parent, a.joint, a.kind) == (b.parent, b.joint, b.kind)
        for field in ("pos", "rot", "axis", "anchor"):
            np.testing.assert_allclose(np.asarray(getattr(a, field), float), getattr(b, field), rtol=0, atol=1e-15)


def test_the_leg_s_tree_is_its_hand_written_dynamics_with_its_lengths_traced():
    """The leg's fast dynamics (its tree, L1 and gravity traced: one program for legs of any length, vmapped over
    them) against the hand-written scalar Newton-Euler that was its fast path (tests/leg_scalar.py), float64,
    relative 1e-12; and float32 stays float32."""
    legs = [random_leg(s) for s in range(4)]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *legs)
    q, qd, qdd = (np.asarray(x) for x in rb.random_states(rb.Robot.leg(), jax.random.key(3), 4, jnp.float64))
    pis = jax.vmap(jaxleg.inertial_parameters)(batch)
    tau = jax.jit(jax.vmap(jaxleg.inverse_dynamics_ne))(batch, q, qd, qdd)
    mass = jax.jit(jax.vmap(jaxleg.mass_matrix_ne))(batch, q)
    for i, p in enumerate(legs):
        assert _relative(tau[i], leg_scalar.inverse_dynamics(p, pis[i], q[i], qd[i], qdd[i])) <= 1e-12
        assert _relative(mass[i], leg_scalar.mass_matrix(p, pis[i], q[i])) <= 1e-12
    p32 = jax.tree.map(lambda x: x.astype(jnp.float32), legs[0])
    q32 = jnp.asarray(q[0], jnp.float32)
    assert jaxleg.forward_dynamics_ne(p32, q32, q32, q32).dtype == jnp.float32
    assert jaxleg.inertial_regressor_ne(p32, q32, q32, q32).dtype == jnp.float32


@pytest.mark.parametrize("name", ["leg", "branched", pytest.param("ur5", marks=pytest.mark.slow)])
def test_the_lagrangian_regressor_is_the_recursive_one(name):
    robot, _ = _model(name)
    pi = robot.inertials(jnp.float64)
    (q,), (qd,), (qdd,) = _states(robot, 1, seed=2)
    lagrangian = jax.jit(rb.lagrangian_regressor, static_argnums=0)(robot, q, qd, qdd)
    assert _relative(lagrangian, rb.inertial_regressor(robot, q, qd, qdd)) <= 1e-9
    assert _relative(lagrangian @ pi.ravel(), rb.inverse_dynamics(robot, pi, q, qd, qdd)) <= 1e-9


def test_power_balance_and_forward_dynamics():
    """d/dt (T + V) = qd . tau without other forces (a physical identity), and forward dynamics inverts inverse."""
    robot, _ = _model("branched")
    pi = robot.inertials(jnp.float64)
    (q,), (qd,), (tau,) = _states(robot, 1, seed=3)
    qdd = rb.forward_dynamics(robot, pi, q, qd, tau)
    assert _relative(rb.inverse_dynamics(robot, pi, q, qd, qdd), tau) <= 1e-10
    energy = lambda x, xd: rb.kinetic_energy(robot, pi, x, xd) + rb.potential_energy(robot, pi, x)
    _, power = jax.jvp(energy, (q, qd), (qd, qdd))
    assert abs(float(power) - float(qd @ tau)) <= 1e-10 * float(np.abs(qd) @ np.abs(tau))


def test_float32_jit_vmap_and_grad():
    robot, _ = _model("panda")
    q, qd, qdd = _states(robot, 16)
    tau64 = jax.vmap(lambda *x: rb.inverse_dynamics(robot, robot.inertials(jnp.float64), *x))(q, qd, qdd)
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    tau32 = jax.jit(jax.vmap(lambda *x: rb.inverse_dynamics(robot, robot.inertials(jnp.float32), *x)))(
        f32(q), f32(qd), f32(qdd))
    assert tau32.dtype == jnp.float32 and _relative(tau32, np.asarray(tau64)) <= 1e-4
    grad = jax.grad(lambda pi: jnp.sum(rb.inverse_dynamics(robot, pi, q[0], qd[0], qdd[0]) ** 2))(
        robot.inertials(jnp.float64))
    assert grad.shape == (robot.nbody, 10) and bool(jnp.all(jnp.isfinite(grad)))


def test_physical_consistency_for_any_number_of_bodies():
    robot, _ = _model("panda")
    pi = robot.inertials(jnp.float64).ravel()
    assert bool(jaxleg.is_physical(pi)) and not bool(jaxleg.is_physical(pi.at[10].set(-1.0)))
    np.testing.assert_allclose(jaxleg.from_log_cholesky(jaxleg.to_log_cholesky(pi)), pi, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("change, message", [
    ('<joint name="c" type="hinge" axis="0.6 0 0.8" range="-2 2"/>', ('<joint name="c" type="ball"/>',
                                                                   "joint 'c' is a ball joint")),
    ('</body></worldbody>', ('</body><body name="f"><freejoint name="fly"/><inertial pos="0 0 0" mass="1" '
                             'diaginertia="1 1 1"/></body></worldbody>', "joint 'fly' is a free joint")),
    ('</worldbody>', ('</worldbody><equality><joint joint1="a1" joint2="c"/></equality>', "1 equality constraints")),
])
def test_what_a_robot_cannot_be_is_refused_naming_it(change, message):
    text, expected = BRANCHED.replace(change, message[0], 1), message[1]
    assert text != BRANCHED
    with pytest.raises(ValueError, match=expected):
        rb.Robot.from_mujoco(mujoco.MjModel.from_xml_string(text))


def test_a_missing_file_and_what_mujoco_refuses_are_one_error_naming_them(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        rb.Robot.from_file(tmp_path / "absent.urdf")
    leaf = BRANCHED.replace('<inertial pos="0 0 0.05" mass="0.7" diaginertia="0.004 0.003 0.002"/>', "")
    (tmp_path / "massless.xml").write_text(leaf)
    with pytest.raises(ValueError, match="Element name 'c'"):  # MuJoCo's compiler: a moving body of no inertia
        rb.Robot.from_file(tmp_path / "massless.xml")


def test_the_robot_is_static_structure():
    robot, _ = _model("branched")
    again, _ = _model("branched")
    assert hash(robot) == hash(again) and robot == again
    assert (robot.nv, robot.nbody, robot.joint_types) == (5, 3, ("hinge", "hinge", "hinge", "slide", "hinge"))
    assert robot.body_parents == (-1, 0, 0) and robot.joint_ranges[0] == (-np.inf, np.inf)
    assert robot.joint_ranges[2] == (-1.0, 1.0)


@pytest.mark.parametrize("name", [pytest.param("panda", marks=pytest.mark.slow), "branched"])  # the Panda: 60 s
def test_the_top_level_dynamics_take_a_robot(name):
    """jaxleg.mass_matrix, inverse_dynamics, forward_dynamics and coriolis_matrix of a ``RobotParams``: its tree's
    Lagrangian, equal to the recursive forms; dM/dt - 2C skew-symmetric; the fast ones (``*_ne``) its tree's."""
    robot, _ = _model(name)
    p, pi = robot.params(jnp.float64), robot.inertials(jnp.float64)
    (q, qd, qdd), = zip(*_states(robot, 1, seed=9))
    assert _relative(jaxleg.mass_matrix(p, q), rb.mass_matrix(robot, pi, q)) <= 1e-9
    tau = rb.inverse_dynamics(robot, pi, q, qd, qdd)
    assert _relative(jaxleg.inverse_dynamics(p, q, qd, qdd), tau) <= 1e-9
    assert _relative(jaxleg.inverse_dynamics_ne(p, q, qd, qdd), tau) <= 1e-12
    assert _relative(jaxleg.inertial_regressor_ne(p, q, qd, qdd) @ pi.ravel(), tau) <= 1e-12
    assert _relative(jaxleg.forward_dynamics_ne(p, q, qd, tau), qdd) <= 1e-9
    assert _relative(jaxleg.forward_dynamics(p, q, qd, tau), qdd) <= 1e-9
    m_dot = jax.jvp(lambda q: jaxleg.mass_matrix(p, q), (jnp.asarray(q),), (jnp.asarray(qd),))[1]
    skew = np.asarray(m_dot - 2 * jaxleg.coriolis_matrix(p, q, qd))
    assert np.max(np.abs(skew + skew.T)) <= 1e-9 * np.max(np.abs(m_dot))
