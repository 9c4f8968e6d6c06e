"""Rigid-body dynamics of any ``Robot`` as pure JAX functions of its static structure and arrays.

The fast path is the recursive Newton-Euler algorithm over the tree in each frame's own coordinates,
spatial vectors as pairs of 3-vectors (angular, linear), a Python loop over the static frames: no
scatter and no traced gather, so the Pallas interpreter takes it. The mass matrix is the
composite-rigid-body algorithm, and the regressor is recursive too: each body's force regressor
carried up its path to the root. The reference is the Lagrangian: kinetic and potential energy
from the frames' poses and velocities, the torque by the Euler-Lagrange equation through ``jax``
derivatives, and from it the regressor by ``jax.jacfwd``, the product card's construction (tested
equal to the fast one).

Shapes: q, qd, qdd, tau (nv,) in rad or m, rad/s or m/s, N m or N; pi (nbody, 10) as
``Robot.inertials``; the regressor (nv, 10 nbody) with regressor @ pi.ravel() = tau.
"""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np

from jaxleg import _linalg
from jaxleg._inertia import parallel_axis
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


def _pack(m, h, inertia):
    """(10,) of a body's mass (), first moment (3,) and inertia (3, 3), ``_unpack``'s inverse."""
    upper = [inertia[i, j] for i, j in ((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2))]
    return jnp.concatenate([m[None], h, jnp.stack(upper)])


def about_com(pi_body):
    """One body's (10,) as its mass (), CoM (3,) m and inertia about the CoM (3, 3) kg m^2."""
    m, h, i_o = _unpack(pi_body)
    c = h / m
    return m, c, i_o - parallel_axis(m, c)


def scaled_body(pi_body, mass, com, inertia):
    """One body's (10,) with its mass times ``mass``, its CoM (from the frame's origin) times ``com`` and its
    rotational inertia about the CoM times ``inertia`` (scalar factors)."""
    m, c, i_com = about_com(pi_body)
    m_new, c_new = m * mass, c * com
    return _pack(m_new, m_new * c_new, i_com * inertia + parallel_axis(m_new, c_new))


def _body_of_frame(robot: Robot) -> dict:
    return {frame: b for b, frame in enumerate(robot.body_frames)}


def _forward_pass(robot: Robot, q, qd, qdd, gravity):
    """Each frame's placement in its parent (axes, origin, motion subspace or None) and its spatial velocity and
    acceleration (angular, linear) in its own axes, the base accelerating at -gravity (3,)."""
    zero = jnp.zeros(3, q.dtype)
    placements, motion = [], []
    for frame in robot.frames:
        rot, pos, s = _placement(frame, q)
        (wp, vp), (ap_w, ap_v) = ((zero, zero), (zero, -gravity)) if frame.parent < 0 else motion[frame.parent]
        w, v = _motion_in(rot, pos, wp, vp)
        aw, av = _motion_in(rot, pos, ap_w, ap_v)
        if s is not None:
            j = frame.joint
            sw, sv = s[0] * qd[j], s[1] * qd[j]
            aw, av = aw + s[0] * qdd[j] + jnp.cross(w, sw), av + s[1] * qdd[j] + jnp.cross(w, sv) + jnp.cross(v, sw)
            w, v = w + sw, v + sv
        placements.append((rot, pos, s))
        motion.append(((w, v), (aw, av)))
    return placements, motion


def _body_force(pi_body, velocity, acceleration):
    """The spatial force (moment, force) I a + v x* I v of one body, (3,), (3,), at its frame's origin."""
    (w, v), (aw, av) = velocity, acceleration
    m, h, inertia = _unpack(pi_body)
    n, f = _linalg.matmul(inertia, w) + jnp.cross(h, v), m * v + jnp.cross(w, h)
    na, fa = _linalg.matmul(inertia, aw) + jnp.cross(h, av), m * av + jnp.cross(aw, h)
    return na + jnp.cross(w, n) + jnp.cross(v, f), fa + jnp.cross(w, f)


def _to_parent(rot, pos, n, f):
    """A spatial force (n, f) at a frame's origin in its axes, at its parent's origin in the parent's axes (the
    trailing axes of n and f, if any, ride along: (3,) or (3, k))."""
    fp = _linalg.matmul(rot, f)
    return _linalg.matmul(rot, n) + jnp.cross(pos, fp, axis=0), fp


def as_bodies(robot: Robot, pi):
    """pi (10 nbody,) or (nbody, 10) as (nbody, 10)."""
    return pi.reshape(robot.nbody, 10)


def _gravity(robot: Robot, gravity, dtype):
    return jnp.asarray(robot.gravity if gravity is None else gravity, dtype)


def inverse_dynamics(robot: Robot, pi, q, qd, qdd, gravity=None):
    """tau (nv,) of the tree with inertial parameters pi (nbody, 10) at q, qd, qdd; gravity (3,) m/s^2 in the
    world frame, default the robot's (zeros: no gravity)."""
    placements, motion = _forward_pass(robot, q, qd, qdd, _gravity(robot, gravity, q.dtype))
    bodies, zero = _body_of_frame(robot), jnp.zeros(3, q.dtype)
    forces = [list(_body_force(pi[bodies[i]], *motion[i])) if i in bodies else [zero, zero]
              for i in range(len(robot.frames))]
    tau = [None] * robot.nv
    for i in reversed(range(len(robot.frames))):
        frame, (rot, pos, s), (n, f) = robot.frames[i], placements[i], forces[i]
        if s is not None:
            tau[frame.joint] = _linalg.dot(s[0], n) + _linalg.dot(s[1], f)
        if frame.parent >= 0:
            n_parent, f_parent = _to_parent(rot, pos, n, f)
            forces[frame.parent][0] = forces[frame.parent][0] + n_parent
            forces[frame.parent][1] = forces[frame.parent][1] + f_parent
    return jnp.stack(tau)


def inertial_regressor(robot: Robot, q, qd, qdd, gravity=None):
    """Y (nv, 10 nbody) with Y @ pi.ravel() = inverse_dynamics(robot, pi, ...), recursively: each body's force
    regressor (6, 10) (the force is linear in its parameters) carried up its path to the root, each joint on the
    way taking its motion subspace's share; zeros where a joint is not on a body's path."""
    placements, motion = _forward_pass(robot, q, qd, qdd, _gravity(robot, gravity, q.dtype))
    zero = jnp.zeros(10, q.dtype)
    blocks = [[zero] * robot.nbody for _ in range(robot.nv)]
    for b, i in enumerate(robot.body_frames):
        n, f = jax.jacfwd(lambda x: _body_force(x, *motion[i]))(zero)  # (3, 10) each
        while i >= 0:
            frame, (rot, pos, s) = robot.frames[i], placements[i]
            if s is not None:
                blocks[frame.joint][b] = _linalg.matmul(s[0], n) + _linalg.matmul(s[1], f)
            n, f = _to_parent(rot, pos, n, f)
            i = frame.parent
    return jnp.stack([jnp.concatenate(row) for row in blocks])


def _moved(pi_body, rot, pos):
    """A body's (10,) parameters about the parent's origin in its axes, from those about its frame's origin: the
    frame has axes rot and origin pos in the parent. I' = R I R^T + m (|p|^2 1 - p p^T) + 2 (p.h') 1 - p h'^T - h' p^T
    with h' = R h, the first moment about the parent's origin then m p + h'."""
    m, h, inertia = _unpack(pi_body)
    h_rot = _linalg.matmul(rot, h)
    eye = jnp.eye(3, dtype=pi_body.dtype)
    i_new = (_linalg.matmul(rot, _linalg.matmul(inertia, rot.T)) + parallel_axis(m, pos)
             + 2.0 * _linalg.dot(pos, h_rot) * eye - jnp.outer(pos, h_rot) - jnp.outer(h_rot, pos))
    return _pack(m, m * pos + h_rot, i_new)


def mass_matrix(robot: Robot, pi, q):
    """M(q) (nv, nv) by the composite-rigid-body algorithm: each frame's composite inertia (its subtree's, as 10
    parameters about its origin), the force I^c S of its joint's unit motion carried up to the root, each joint on
    the way taking its share."""
    placements = [_placement(frame, q) for frame in robot.frames]
    bodies = _body_of_frame(robot)
    composite = [pi[bodies[i]] if i in bodies else jnp.zeros(10, q.dtype) for i in range(len(robot.frames))]
    for i in reversed(range(len(robot.frames))):
        parent = robot.frames[i].parent
        if parent >= 0:
            composite[parent] = composite[parent] + _moved(composite[i], *placements[i][:2])
    rows = [[None] * robot.nv for _ in range(robot.nv)]
    for i, frame in enumerate(robot.frames):
        s = placements[i][2]
        if s is None:
            continue
        m, h, inertia = _unpack(composite[i])
        n, f = _linalg.matmul(inertia, s[0]) + jnp.cross(h, s[1]), m * s[1] + jnp.cross(s[0], h)
        k = i
        while k >= 0:
            up, (rot, pos, sk) = robot.frames[k], placements[k]
            if sk is not None:
                rows[up.joint][frame.joint] = rows[frame.joint][up.joint] = _linalg.dot(sk[0], n) + _linalg.dot(
                    sk[1], f)
            n, f = _to_parent(rot, pos, n, f)
            k = up.parent
    zero = jnp.zeros((), q.dtype)
    return jnp.stack([jnp.stack([zero if x is None else x for x in row]) for row in rows])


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


def finite_ranges(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """Each joint's (lower, upper), (nv,) each: its range, +-pi rad or +-1 m where a hinge or slide is unlimited."""
    wide = np.array([np.pi if kind == "hinge" else 1.0 for kind in robot.joint_types])
    ranges = np.array(robot.joint_ranges, float).reshape(robot.nv, 2)
    return np.where(np.isfinite(ranges[:, 0]), ranges[:, 0], -wide), np.where(np.isfinite(ranges[:, 1]),
                                                                              ranges[:, 1], wide)


def descendants(robot: Robot) -> np.ndarray:
    """(nbody, nbody) of 0/1: entry (i, j) is 1 where body j is body i or below it."""
    below = np.eye(robot.nbody)
    for j in range(robot.nbody):
        i = robot.body_parents[j]
        while i >= 0:
            below[i, j], i = 1.0, robot.body_parents[i]
    return below


def random_states(robot: Robot, key, n: int, dtype=None):
    """n states (q, qd, qdd), each (n, nv): q uniform within each joint's range (``finite_ranges``), qd and qdd
    standard normal (rad/s, rad/s^2 or m/s, m/s^2)."""
    kq, kqd, kqdd = jax.random.split(key, 3)
    lower, upper = (jnp.asarray(x, dtype) for x in finite_ranges(robot))
    q = jax.random.uniform(kq, (n, robot.nv), lower.dtype, lower, upper)
    return q, jax.random.normal(kqd, q.shape, q.dtype), jax.random.normal(kqdd, q.shape, q.dtype)
