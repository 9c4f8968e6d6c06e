"""Native MuJoCo Warp (MJWarp) as a throughput peer: the open loop of the leg or of any robot, one world per leg.

Needs ``warp-lang`` (``pip install "mujoco-mjx[warp]"``). MJWarp steps in float32. Each world gets its
leg's inertials (``jaxleg``'s MJX ``leg_model``, so the same principal frames) and MJWarp's
``set_const`` recomputes the constants derived from them (subtree masses, inverse weights) per world.
A robot (``p_nom`` a ``RobotParams``) is built from ``robot_mjcf``, its bodies' fields written per world.
"""

import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import jaxleg
from jaxleg import _mjx_plant
from jaxleg._robot import RobotParams

try:
    import warp as wp
except ImportError:  # open_loop says so; the other rows run without warp
    wp = None

LEG_FIELDS = ("body_pos", "body_mass", "body_ipos", "body_inertia", "body_iquat")
DERIVED = ("body_subtreemass", "body_invweight0", "dof_invweight0", "actuator_acc0")


def mjcf(p, timestep: float) -> str:
    """MJCF text of one leg or robot p (a single LegParams or RobotParams)."""
    if isinstance(p, RobotParams):
        return jaxleg.robot.robot_mjcf(p.robot, np.asarray(p.pi, np.float64), timestep=timestep)
    return jaxleg.mjx.to_mjcf(p, timestep=timestep)


def hold_law(p_nom, ref, gains, config):
    """The open-loop rows' torque law, tau_k = kp (q_ref_k - q) - kd qd + g_k over the k-th 10 ms hold:
    (kp, kd) (nv,) N m/rad, N m s/rad (N/m, N s/m on a slide) and (q_ref, g) (n_steps, nv) rad, N m, float64.

    kp, kd are the CTC gains times each joint's effective inertia 1/(M^-1)_ii at the reference's start, g the
    nominal gravity torque along the reference (p_nom: the leg's or a robot's). The effective inertia is what a
    joint feels with the others free; on a coupled arm it is far below M's diagonal (the Panda's first joint:
    0.048 against 1.63 kg m^2), and gains on the diagonal made the 10 ms hold diverge on most Panda arms. Gains
    that low cannot hold the leg's hip against gravity alone (it sagged toward the gimbal lock: 24 % of 65 536
    legs over 10 s): the gravity feed-forward holds it. In MuJoCo C, 512 of 512 legs (10 s) and 512 of 512 Panda
    arms (2 s) stay stable under it."""
    q0 = ref(0.0).q
    effective = 1.0 / np.diagonal(np.linalg.inv(np.asarray(jaxleg.mass_matrix_ne(p_nom, q0), np.float64)))
    q_ref = jax.vmap(lambda k: ref(k * config.control_dt).q)(np.arange(config.n_steps))
    g = jax.vmap(lambda q: jaxleg.bias_torque_ne(p_nom, q, jnp.zeros_like(q)))(q_ref)
    return (effective * np.asarray(gains.kp), effective * np.asarray(gains.kd),
            np.asarray(q_ref, np.float64), np.asarray(g, np.float64))


def c_reference(p, ref, law, config):
    """Final (q, qd) of one leg p from ref's start under the hold law (hold_law's four arrays) in MuJoCo C,
    float64: the oracle; NaN where MuJoCo found the simulation unstable (it resets the state then)."""
    model = mujoco.MjModel.from_xml_string(mjcf(p, config.plant_dt))
    data = mujoco.MjData(model)
    kp, kd, q_ref, g = law
    r0 = ref(0.0)
    data.qpos[:], data.qvel[:] = np.asarray(r0.q), np.asarray(r0.qd)
    for k in range(config.n_steps):
        data.ctrl[:] = kp * (q_ref[k] - data.qpos) - kd * data.qvel + g[k]
        mujoco.mj_step(model, data, config.substeps)
    if data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number:  # MuJoCo went unstable and reset the state
        return np.full_like(data.qpos, np.nan), np.full_like(data.qvel, np.nan)
    return data.qpos.copy(), data.qvel.copy()


def open_loop(legs, p_nom, ref, gains, config, repeat: int, check_legs: int = 4) -> dict:
    """Time MJWarp's open loop over legs (a batched LegParams or RobotParams): a PD torque held over each
    control period.

    On a GPU one control period (the torque kernel, ``config.substeps`` RK4 steps, the step counter) is
    captured as a CUDA graph and launched ``config.n_steps`` times. Returns run_s (best of repeat),
    setup_s (model, data and, on a GPU, the graph), finite (legs with finite final state) and
    c_gap_rad (max |q - MuJoCo C's| at the end over the first check_legs legs).
    """
    if wp is None:
        raise ImportError("the mjwarp row needs warp-lang: pip install 'mujoco-mjx[warp]'")
    from mujoco.mjx.third_party import mujoco_warp as mjw

    robot = isinstance(p_nom, RobotParams)
    if not robot and not np.allclose(np.asarray(legs.gravity), np.asarray(p_nom.gravity)):
        raise ValueError("the MJWarp row shares gravity between worlds; these legs' gravity differs")
    start = time.perf_counter()
    n, nv = int(legs.mass.shape[0]), int(np.asarray(ref(0.0).q).shape[-1])
    mj = mujoco.MjModel.from_xml_string(mjcf(p_nom, config.plant_dt))
    base = _mjx_plant.base_model(p_nom, config.plant_dt)
    per_leg = jax.vmap(lambda p: _mjx_plant.leg_model(base, p))(legs)
    fields = LEG_FIELDS[1:] if robot else LEG_FIELDS  # a robot's bodies keep their positions
    model = mjw.put_model(mj, batch_sizes={f: n for f in fields + DERIVED})
    for f in fields:
        getattr(model, f).assign(np.asarray(getattr(per_leg, f), np.float32))
    data = mjw.make_data(mj, nworld=n)
    mjw.set_const(model, data)

    r0 = ref(0.0)
    q0 = np.tile(np.asarray(r0.q, np.float32), (n, 1))
    qd0 = np.tile(np.asarray(r0.qd, np.float32), (n, 1))
    law = hold_law(p_nom, ref, gains, config)
    kp, kd, q_ref, g = (wp.array(a.astype(np.float32), dtype=float) for a in law)
    step = wp.zeros(1, dtype=int)

    def period():
        wp.launch(pd_torque, dim=(n, nv), inputs=[step, q_ref, g, kp, kd, data.qpos, data.qvel, data.ctrl])
        for _ in range(config.substeps):
            mjw.step(model, data)
        wp.launch(advance, dim=1, inputs=[step])

    def reset():
        data.qpos.assign(q0)
        data.qvel.assign(qd0)
        step.zero_()

    graph = None
    if wp.get_device().is_cuda:
        reset()
        period()  # compiles and loads every kernel before the capture
        with wp.ScopedCapture() as capture:
            period()
        graph = capture.graph
    wp.synchronize()
    setup_s = time.perf_counter() - start

    best = np.inf
    for _ in range(repeat):
        reset()
        wp.synchronize()
        start = time.perf_counter()
        for _ in range(config.n_steps):
            wp.capture_launch(graph) if graph is not None else period()
        wp.synchronize()
        best = min(best, time.perf_counter() - start)
    q = data.qpos.numpy()
    finite = int(np.sum(np.all(np.isfinite(q), axis=1) & np.all(np.isfinite(data.qvel.numpy()), axis=1)))
    gap = max(np.max(np.abs(c_reference(jax.tree.map(lambda x: np.asarray(x[i], np.float64), legs), ref, law,
                                        config)[0] - q[i]))
              for i in range(min(check_legs, n)))
    return dict(run_s=best, setup_s=setup_s, finite=finite, c_gap_rad=float(gap))


if wp is not None:
    @wp.kernel
    def pd_torque(step: wp.array(dtype=int), q_ref: wp.array2d(dtype=float), g: wp.array2d(dtype=float),
                  kp: wp.array(dtype=float), kd: wp.array(dtype=float), qpos: wp.array2d(dtype=float),
                  qvel: wp.array2d(dtype=float), ctrl: wp.array2d(dtype=float)):
        """ctrl = kp (q_ref[step] - qpos) - kd qvel + g[step] (hold_law), a world and a joint per thread."""
        world, joint = wp.tid()
        k = step[0]
        ctrl[world, joint] = (kp[joint] * (q_ref[k, joint] - qpos[world, joint]) - kd[joint] * qvel[world, joint]
                              + g[k, joint])

    @wp.kernel
    def advance(step: wp.array(dtype=int)):
        step[0] = step[0] + 1
