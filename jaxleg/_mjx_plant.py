"""The MuJoCo MJX plant: the ``to_mjcf`` leg stepped by MJX, one model per leg.

``leg_model(base, p)`` writes a leg's inertials into an MJX model so that its
dynamics are those of ``p``. MuJoCo stores each body's inertia in its principal
frame (``body_inertia`` diagonal, ``body_iquat`` the frame), so the tensor is
diagonalised here; the constants MuJoCo derives from masses at compile time
(``body_subtreemass``, ``dof_invweight0``, ``dof_M0``) are recomputed from ``p`` as well,
because writing masses or inertias into a batched model leaves them stale
(mujoco#1607). MJX of this release recomputes subtree masses every step, and
``dof_invweight0`` only matters for constraints (friction loss), but a model
whose every field describes the same leg is the only one that stays right.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxleg import _linalg, _mjcf, _newton_euler, _robot_mjcf, _tree
from jaxleg._dims import LEG
from jaxleg._params import LegParams
from jaxleg._plant import Plant, PlantEffects
from jaxleg._robot import RobotParams

MJX_INTEGRATORS = {"rk4": "RK4", "euler": "Euler"}
MJX_IMPLS = ("jax", "warp")


def _quat_from_matrix(r: jax.Array) -> jax.Array:
    """Unit quaternion (w, x, y, z) of a rotation matrix (3, 3), by Shepperd's branches."""
    t = jnp.trace(r)
    cands = jnp.stack([
        jnp.stack([1.0 + t, r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]),
        jnp.stack([r[2, 1] - r[1, 2], 1.0 + r[0, 0] - r[1, 1] - r[2, 2], r[0, 1] + r[1, 0], r[0, 2] + r[2, 0]]),
        jnp.stack([r[0, 2] - r[2, 0], r[0, 1] + r[1, 0], 1.0 - r[0, 0] + r[1, 1] - r[2, 2], r[1, 2] + r[2, 1]]),
        jnp.stack([r[1, 0] - r[0, 1], r[0, 2] + r[2, 0], r[1, 2] + r[2, 1], 1.0 - r[0, 0] - r[1, 1] + r[2, 2]]),
    ])
    best = jnp.argmax(jnp.stack([t, r[0, 0], r[1, 1], r[2, 2]]))
    q = cands[best]
    return q / jnp.linalg.norm(q)


def principal_inertia(inertia: jax.Array):
    """Principal moments (3,) kg m^2 and the principal frame as a quaternion (4,), w first."""
    moments, axes = jnp.linalg.eigh(0.5 * (inertia + inertia.T))
    axes = axes * jnp.where(jnp.linalg.det(axes) < 0, -1.0, 1.0)  # a proper rotation
    return moments, _quat_from_matrix(axes)


def base_model(p: LegParams | RobotParams, plant_dt: float, integrator: str = "rk4", impl: str = "jax"):
    """The MJX model of leg p (concrete, single) or of p's robot (``robot_mjcf``), stepped at plant_dt s by MJX's
    ``impl`` (a robot's: "jax"); a template for leg_model."""
    import mujoco
    from mujoco import mjx
    if integrator not in MJX_INTEGRATORS:
        raise ValueError(f"integrator = {integrator!r}; expected one of {tuple(MJX_INTEGRATORS)}")
    if impl not in MJX_IMPLS:
        raise ValueError(f"impl = {impl!r}; expected one of {MJX_IMPLS}")
    rate = dict(timestep=plant_dt, integrator=MJX_INTEGRATORS[integrator])
    if isinstance(p, RobotParams):
        if impl != "jax":  # make_data builds Warp data from the leg's MJCF
            raise ValueError(f"impl = {impl!r} for the robot {p.robot.name!r}; expected 'jax' (MJX's Warp "
                             "implementation runs the paper's leg only)")
        xml = _robot_mjcf.robot_mjcf(p.robot, p.pi, **rate)
    else:
        xml = _mjcf.to_mjcf(p, **rate)
    return mjx.put_model(mujoco.MjModel.from_xml_string(xml), impl=impl)


def make_data(model):
    """MJX data for ``model`` (a ``base_model`` or ``leg_model``, of either implementation), all state zero.

    MJX builds Warp data only from a ``mujoco.MjModel``; every jaxleg model has the
    ``to_mjcf`` leg's structure, and data depends on the structure alone.
    """
    import mujoco
    from mujoco import mjx
    if model.impl == mjx.Impl.JAX:
        return mjx.make_data(model)
    with jax.ensure_compile_time_eval():  # concrete numbers, also where this is traced
        xml = _mjcf.to_mjcf(LegParams.default())
    return mjx.make_data(mujoco.MjModel.from_xml_string(xml), impl=model.impl)


def _with_effects(base, m0, effects: PlantEffects | None):
    """base with effects' joint damping and armature, and the mass matrix m0 at qpos0 with that armature."""
    if effects is None:
        return base, m0
    dtype = base.body_mass.dtype
    return (base.replace(dof_damping=effects.damping.astype(dtype), dof_armature=effects.armature.astype(dtype)),
            m0 + jnp.diag(effects.armature.astype(dtype)))


def robot_model(base, p: RobotParams, effects: PlantEffects | None = None):
    """``base`` (``base_model`` of p's robot) with robot p's inertials and derived constants (traceable,
    vmappable): bodies 1..nbody are the robot's, as ``robot_mjcf`` numbers them; qpos0 is zero."""
    robot, dtype = p.robot, base.body_mass.dtype
    mass, com, i_com = jax.vmap(_tree.about_com)(p.pi.astype(dtype))
    moments, quats = jax.vmap(principal_inertia)(i_com)
    below = jnp.asarray(_tree.descendants(robot), dtype)  # (nbody, nbody): body j in body i's subtree
    base, m0 = _with_effects(base, _tree.mass_matrix(robot, p.pi.astype(dtype), jnp.zeros(robot.nv, dtype)), effects)
    bodies = slice(1, robot.nbody + 1)
    return base.replace(
        body_mass=base.body_mass.at[bodies].set(mass),
        body_ipos=base.body_ipos.at[bodies].set(com),
        body_inertia=base.body_inertia.at[bodies].set(moments),
        body_iquat=base.body_iquat.at[bodies].set(quats),
        body_subtreemass=base.body_subtreemass.at[0].set(mass.sum()).at[bodies].set(_linalg.matmul(below, mass)),
        dof_invweight0=jnp.diagonal(jnp.linalg.inv(m0)),
        dof_M0=jnp.diagonal(m0),
    )


def leg_model(base, p: LegParams | RobotParams, effects: PlantEffects | None = None):
    """``base`` with the inertials, upper length, gravity and derived constants of leg p (traceable, vmappable);
    a robot's p: ``robot_model``.

    ``effects``, if given, sets the joints' damping and armature (its friction is
    applied per step by ``plant_steps``). Left as in ``base``: the lower link's length
    lives only in cosmetic geoms and the tip site, and ``body_invweight0`` only scales
    contact constraints, which this model has none of.
    """
    if isinstance(p, RobotParams):
        return robot_model(base, p, effects)
    dtype = base.body_mass.dtype
    moments, quats = jax.vmap(principal_inertia)(p.inertia.astype(dtype))
    mass = p.mass.astype(dtype)
    q0 = jnp.zeros(LEG.joints, dtype)
    base, m0 = _with_effects(base, _newton_euler.mass_matrix_ne(jax.tree.map(lambda x: x.astype(dtype), p), q0),
                             effects)
    return base.replace(
        body_pos=base.body_pos.at[2, 2].set(p.upper_length.astype(dtype)),
        body_mass=base.body_mass.at[1:3].set(mass),
        body_ipos=base.body_ipos.at[1:3].set(p.com.astype(dtype)),
        body_inertia=base.body_inertia.at[1:3].set(moments),
        body_iquat=base.body_iquat.at[1:3].set(quats),
        body_subtreemass=base.body_subtreemass.at[0].set(mass.sum()).at[1].set(mass.sum()).at[2].set(mass[1]),
        dof_invweight0=jnp.diagonal(jnp.linalg.inv(m0)),
        dof_M0=jnp.diagonal(m0),
        opt=base.opt.replace(gravity=p.gravity.astype(dtype)),
    )


LEG_FIELDS = ("body_pos", "body_mass", "body_ipos", "body_inertia", "body_iquat", "body_subtreemass",
              "dof_invweight0", "dof_M0", "dof_damping", "dof_armature")


def choose(pred, model_false, model_true):
    """model_true where pred else model_false, for two ``leg_model`` outputs of one base."""
    fields = {f: jnp.where(pred, getattr(model_true, f), getattr(model_false, f)) for f in LEG_FIELDS}
    gravity = jnp.where(pred, model_true.opt.gravity, model_false.opt.gravity)
    return model_false.replace(opt=model_false.opt.replace(gravity=gravity), **fields)


def plant_steps(model, data, q, qd, tau, n: int, effects: PlantEffects | None = None):
    """n MJX steps under constant motor torque tau; returns (q, qd, qacc at the start).

    The start's acceleration comes from its own ``mjx.forward``: after an RK4
    step MJX's ``qacc`` holds the stages' weighted mean, not the acceleration at
    the step's start. ``effects``' Coulomb friction enters as ``qfrc_applied``,
    set from the velocity at each step's start.
    """
    from mujoco import mjx
    friction = (lambda qd: -effects.friction_torque(qd)) if effects is not None else jnp.zeros_like
    step = lambda _, d: mjx.step(model, d.replace(qfrc_applied=friction(d.qvel)))
    # MJX's own matrix products are traced here at full precision (not TF32 on GPUs); the scope
    # ends with this function, JAX's configuration is left as it was.
    with jax.default_matmul_precision("highest"):
        d0 = mjx.forward(model, data.replace(qpos=q, qvel=qd, ctrl=tau, qfrc_applied=friction(qd)))
        d1 = jax.lax.fori_loop(0, n, step, d0)
    return d1.qpos, d1.qvel, d0.qacc


def mjx_plant(model, data, substeps: int, effects: PlantEffects | None = None) -> Plant:
    """The MJX model (``leg_model``) as a ``Plant``: substeps MJX steps per control period from data's buffers."""
    def step(state, tau):
        q, qd, qdd = plant_steps(model, data, state[0], state[1], tau, substeps, effects)
        return (q, qd), qdd
    return Plant(step)
