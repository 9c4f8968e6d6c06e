"""Rigid-body dynamics of any ``Robot`` as pure JAX functions of its static structure and arrays.

The fast path is the recursive Newton-Euler algorithm over the tree in each frame's own coordinates,
spatial vectors as pairs of 3-vectors (angular, linear), a Python loop over the static frames: no
scatter and no traced gather, so the Pallas interpreter takes it. The mass matrix is its derivative
in qdd and the regressor its derivative in the inertial parameters (both exact: it is linear in
each). The reference is the Lagrangian: kinetic and potential energy from the frames' poses and
velocities, the torque by the Euler-Lagrange equation through ``jax`` derivatives, and from it the
regressor by ``jax.jacfwd``, the product card's construction (tested equal to the fast one).

Shapes: q, qd, qdd, tau (nv,) in rad or m, rad/s or m/s, N m or N; pi (nbody, 10) as
``Robot.inertials``; the regressor (nv, 10 nbody) with regressor @ pi.ravel() = tau.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg import _linalg
from jaxleg._robot import Robot


def _rodrigues(axis, angle):
    """The rotation (3, 3) by angle rad about the unit axis (3,)."""
    a = jnp.asarray(axis, angle.dtype)
    k = jnp.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]], angle.dtype)
    return jnp.eye(3, dtype=angle.dtype) + jnp.sin(angle) * k + (1.0 - jnp.cos(angle)) * _linalg.matmul(k, k)


def _placement(frame, q):
    """The frame in its parent's: (axes (3, 3), origin (3,)), and its joint's motion subspace (angular, linear)
    in the frame, or None."""
    dtype = q.dtype
    rot = jnp.asarray(frame.rot, dtype).reshape(3, 3)
    pos = jnp.asarray(frame.pos, dtype)
    if frame.joint < 0:
        return rot, pos, None
    axis, anchor = jnp.asarray(frame.axis, dtype), jnp.asarray(frame.anchor, dtype)
    if frame.kind == "hinge":
        turn = _rodrigues(axis, q[frame.joint])
        shift = anchor - _linalg.matmul(turn, anchor)
        subspace = (axis, jnp.cross(anchor, axis))
    else:
        turn, shift = jnp.eye(3, dtype=dtype), axis * q[frame.joint]
        subspace = (jnp.zeros(3, dtype), axis)
    return _linalg.matmul(rot, turn), pos + _linalg.matmul(rot, shift), subspace


def _motion_in(rot, pos, w, v):
    """A spatial motion (w, v) at the parent's origin in its axes, at the frame's origin in its axes."""
    return _linalg.matmul(rot.T, w), _linalg.matmul(rot.T, v + jnp.cross(w, pos))


def _unpack(pi_body):
    m, h = pi_body[0], pi_body[1:4]
    xx, xy, yy, xz, yz, zz = (pi_body[k] for k in range(4, 10))
    inertia = jnp.stack([jnp.stack([xx, xy, xz]), jnp.stack([xy, yy, yz]), jnp.stack([xz, yz, zz])])
    return m, h, inertia


def _body_of_frame(robot: Robot) -> dict:
    return {frame: b for b, frame in enumerate(robot.body_frames)}


def inverse_dynamics(robot: Robot, pi, q, qd, qdd, gravity=None):
    """tau (nv,) of the tree with inertial parameters pi (nbody, 10) at q, qd, qdd; gravity (3,) m/s^2 in the
    world frame, default the robot's (zeros: no gravity)."""
    dtype = q.dtype
    g = jnp.asarray(robot.gravity if gravity is None else gravity, dtype)
    bodies, zero = _body_of_frame(robot), jnp.zeros(3, dtype)
    motion, forces, placements = [], [], []
    for i, frame in enumerate(robot.frames):
        rot, pos, s = _placement(frame, q)
        (wp, vp), (ap_w, ap_v) = ((zero, zero), (zero, -g)) if frame.parent < 0 else motion[frame.parent]
        w, v = _motion_in(rot, pos, wp, vp)
        aw, av = _motion_in(rot, pos, ap_w, ap_v)
        if s is not None:
            j = frame.joint
            sw, sv = s[0] * qd[j], s[1] * qd[j]
            aw, av = aw + s[0] * qdd[j] + jnp.cross(w, sw), av + s[1] * qdd[j] + jnp.cross(w, sv) + jnp.cross(v, sw)
            w, v = w + sw, v + sv
        motion.append(((w, v), (aw, av)))
        placements.append((rot, pos, s))
        if i in bodies:
            m, h, inertia = _unpack(pi[bodies[i]])
            n = _linalg.matmul(inertia, w) + jnp.cross(h, v)
            f = m * v + jnp.cross(w, h)
            na = _linalg.matmul(inertia, aw) + jnp.cross(h, av)
            fa = m * av + jnp.cross(aw, h)
            forces.append([na + jnp.cross(w, n) + jnp.cross(v, f), fa + jnp.cross(w, f)])
        else:
            forces.append([zero, zero])
    tau = [None] * robot.nv
    for i in reversed(range(len(robot.frames))):
        frame, (rot, pos, s), (n, f) = robot.frames[i], placements[i], forces[i]
        if s is not None:
            tau[frame.joint] = _linalg.dot(s[0], n) + _linalg.dot(s[1], f)
        if frame.parent >= 0:
            fp = _linalg.matmul(rot, f)
            parent = forces[frame.parent]
            parent[0] = parent[0] + _linalg.matmul(rot, n) + jnp.cross(pos, fp)
            parent[1] = parent[1] + fp
    return jnp.stack(tau)


def mass_matrix(robot: Robot, pi, q):
    """M(q) (nv, nv): inverse dynamics' derivative in qdd, without velocity and gravity."""
    zero = jnp.zeros_like(q)
    return jax.jacfwd(lambda a: inverse_dynamics(robot, pi, q, zero, a, jnp.zeros(3, q.dtype)))(zero)


def bias_torque(robot: Robot, pi, q, qd):
    """C(q, qd) qd + G(q), (nv,): inverse dynamics at qdd = 0."""
    return inverse_dynamics(robot, pi, q, qd, jnp.zeros_like(q))


def gravity_torque(robot: Robot, pi, q):
    """G(q), (nv,)."""
    zero = jnp.zeros_like(q)
    return inverse_dynamics(robot, pi, q, zero, zero)


def forward_dynamics(robot: Robot, pi, q, qd, tau):
    """qdd (nv,) = M(q)^-1 (tau - C(q, qd) qd - G(q))."""
    return jnp.linalg.solve(mass_matrix(robot, pi, q), tau - bias_torque(robot, pi, q, qd))


def inertial_regressor(robot: Robot, q, qd, qdd):
    """Y (nv, 10 nbody) with Y @ pi.ravel() = inverse_dynamics(robot, pi, ...): its exact derivative in pi."""
    shape = (robot.nbody, 10)
    tau = lambda flat: inverse_dynamics(robot, flat.reshape(shape), q, qd, qdd)
    return jax.jacfwd(tau)(jnp.zeros(robot.nbody * 10, q.dtype))


def poses(robot: Robot, q):
    """Each frame's axes (nframes, 3, 3) and origin (nframes, 3) in the world frame."""
    rots, origins = [], []
    for frame in robot.frames:
        rot, pos, _ = _placement(frame, q)
        if frame.parent >= 0:
            rot, pos = _linalg.matmul(rots[frame.parent], rot), origins[frame.parent] + _linalg.matmul(
                rots[frame.parent], pos)
        rots.append(rot)
        origins.append(pos)
    return jnp.stack(rots), jnp.stack(origins)


def kinetic_energy(robot: Robot, pi, q, qd):
    """T (), J: each body's 1/2 m v.v + v.(w x m c) + 1/2 w.I_o w, its frame's velocities in its own axes."""
    (rot, _), (rot_dot, origin_dot) = jax.jvp(lambda x: poses(robot, x), (q,), (qd,))
    total = jnp.zeros((), q.dtype)
    for b, f in enumerate(robot.body_frames):
        v = _linalg.matmul(rot[f].T, origin_dot[f])
        skew = _linalg.matmul(rot[f].T, rot_dot[f])  # R^T dR/dt = [w]x, w in the body's axes
        w = jnp.stack([skew[2, 1], skew[0, 2], skew[1, 0]])
        m, h, inertia = _unpack(pi[b])
        total = total + 0.5 * m * _linalg.dot(v, v) + _linalg.dot(v, jnp.cross(w, h)) + 0.5 * _linalg.dot(
            w, _linalg.matmul(inertia, w))
    return total


def potential_energy(robot: Robot, pi, q):
    """V (), J: -g . (m o + R m c) summed over the bodies."""
    rot, origin = poses(robot, q)
    g = jnp.asarray(robot.gravity, q.dtype)
    return -sum(_linalg.dot(g, pi[b, 0] * origin[f] + _linalg.matmul(rot[f], pi[b, 1:4]))
                for b, f in enumerate(robot.body_frames))


def lagrangian_torque(robot: Robot, pi, q, qd, qdd):
    """tau (nv,) by the Euler-Lagrange equation of L = T - V: d/dt dL/dqd - dL/dq (the reference)."""
    lagrangian = lambda x, xd: kinetic_energy(robot, pi, x, xd) - potential_energy(robot, pi, x)
    d_qd = jax.grad(lagrangian, argnums=1)
    inertia = jax.jacfwd(d_qd, argnums=1)(q, qd)
    mixed = jax.jacfwd(d_qd, argnums=0)(q, qd)
    return _linalg.matmul(inertia, qdd) + _linalg.matmul(mixed, qd) - jax.grad(lagrangian, argnums=0)(q, qd)


def lagrangian_regressor(robot: Robot, q, qd, qdd):
    """Y (nv, 10 nbody) of the Lagrangian torque by ``jax.jacfwd`` in pi: the reference construction."""
    shape = (robot.nbody, 10)
    tau = lambda flat: lagrangian_torque(robot, flat.reshape(shape), q, qd, qdd)
    return jax.jacfwd(tau)(jnp.zeros(robot.nbody * 10, q.dtype))


class BaseParameters(NamedTuple):
    """The combinations of a robot's inertial parameters that joint torques identify (``base_parameters``)."""

    rank: int  # how many: the stacked regressor's numerical rank
    basis: jax.Array  # (10 nbody, rank) orthonormal: the identifiable combinations are basis.T @ pi.ravel()
    singular_values: jax.Array  # (10 nbody,) of the stacked regressor, largest first
    tol: float  # a singular value counts where it is at least tol times the largest


def random_states(robot: Robot, key, n: int, dtype=None):
    """n states (q, qd, qdd), each (n, nv): q uniform within each joint's range (+-pi rad, or +-1 m, where a joint
    is unlimited), qd and qdd standard normal (rad/s, rad/s^2 or m/s, m/s^2)."""
    kq, kqd, kqdd = jax.random.split(key, 3)
    wide = [np.pi if kind == "hinge" else 1.0 for kind in robot.joint_types]
    lower = jnp.asarray([lo if np.isfinite(lo) else -w for (lo, _), w in zip(robot.joint_ranges, wide)], dtype)
    upper = jnp.asarray([hi if np.isfinite(hi) else w for (_, hi), w in zip(robot.joint_ranges, wide)], dtype)
    q = jax.random.uniform(kq, (n, robot.nv), lower.dtype, lower, upper)
    return q, jax.random.normal(kqd, q.shape, q.dtype), jax.random.normal(kqdd, q.shape, q.dtype)


def base_parameters(robot: Robot, key, states: int = 50, tol: float = 1e-9, dtype=None) -> BaseParameters:
    """The rank and an orthonormal basis of the identifiable combinations of robot's parameters: the stacked
    regressor (states x nv, 10 nbody) over ``random_states``, its singular values at least tol x the largest.

    tol 1e-9 suits float64 (the unidentifiable directions' values are rounding, 1e-15 of the largest); in
    float32 a tol near 1e-4 does. A combination that no state excites is not identifiable by any measurement.
    """
    q, qd, qdd = random_states(robot, key, states, dtype)
    stacked = jax.vmap(lambda *x: inertial_regressor(robot, *x))(q, qd, qdd).reshape(-1, robot.nbody * 10)
    _, s, vt = jnp.linalg.svd(stacked, full_matrices=False)
    rank = int(jnp.sum(s >= tol * s[0]))
    return BaseParameters(rank, vt[:rank].T, s, tol)
