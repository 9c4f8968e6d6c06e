"""Rigid-body dynamics of any ``Robot`` as pure JAX functions of its static structure and arrays.

The fast path is the recursive Newton-Euler algorithm over the tree in each frame's own coordinates,
spatial vectors as pairs of 3-vectors (angular, linear), a Python loop over the static frames, written in
scalars (``_scalar``: the frames' constant axes and offsets are Python numbers, so a quarter turn's zeros and
ones cost nothing): no scatter and no traced gather, so the Pallas interpreter takes it, and under ``vmap``
every operation is elementwise over the robots. The mass matrix is the composite-rigid-body algorithm, and the
regressor takes each joint's motion subspace down to the bodies below it, dotted with each body's force at a
unit parameter. The reference is the Lagrangian: kinetic and potential energy from the frames' poses and
velocities, the torque by the Euler-Lagrange equation through ``jax`` derivatives, and from it the regressor by
``jax.jacfwd``, the product card's construction (tested equal to the fast one).

Shapes: q, qd, qdd, tau (nv,) in rad or m, rad/s or m/s, N m or N; pi (nbody, 10) as
``Robot.inertials``; the regressor (nv, 10 nbody) with regressor @ pi.ravel() = tau.
"""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np

from jaxleg import _linalg
from jaxleg import _scalar as sc
from jaxleg._inertia import parallel_axis
from jaxleg._robot import Robot


def _constants(values) -> tuple:
    """A frame's numbers as Python floats (``sc.snap``); an array (the leg's traced length and gravity) as it is."""
    return tuple(x if isinstance(x, jax.Array) else sc.snap(x) for x in values)


def _turn(axis, sin, cos):
    """The rotation by an angle (its sin and cos) about a constant unit axis (3,): cos 1 + sin [a]x + (1 - cos) a a^T,
    three rows; exact zeros and ones where the axis is a coordinate axis."""
    k = ((0, -axis[2], axis[1]), (axis[2], 0, -axis[0]), (-axis[1], axis[0], 0))
    versine = 1 - cos
    rows = []
    for i in range(3):
        row = []
        for j in range(3):
            aa = sc.snap(axis[i] * axis[j])
            if i == j and aa == 1:
                row.append(1)
            else:
                row.append(sc.add_all(cos if i == j else 0, sc.mul(sin, sc.snap(k[i][j])), sc.mul(versine, aa)))
        rows.append(tuple(row))
    return tuple(rows)


def _placement(frame, q, sin, cos):
    """The frame in its parent's: (axes (3, 3) as rows, origin (3,)), and its joint's motion subspace (angular,
    linear) in the frame, or None; tuples of scalars, Python numbers where constant."""
    rot = tuple(_constants(frame.rot[3 * i:3 * i + 3]) for i in range(3))
    pos = _constants(frame.pos)
    if frame.joint < 0:
        return rot, pos, None
    axis, anchor, j = _constants(frame.axis), _constants(frame.anchor), frame.joint
    if frame.kind == "hinge":
        turn = _turn(axis, sin[j], cos[j])
        shift = tuple(sc.sub(a, b) for a, b in zip(anchor, sc.apply(turn, anchor)))
        subspace = (axis, sc.cross(anchor, axis))
    else:
        turn, shift = ((1, 0, 0), (0, 1, 0), (0, 0, 1)), sc.scale(axis, q[j])
        subspace = ((0, 0, 0), axis)
    return sc.matmul(rot, turn), sc.add(pos, sc.apply(rot, shift)), subspace


def _placements(robot: Robot, q):
    sin, cos = sc.sin_cos(q)
    return sc.materialize([_placement(frame, q, sin, cos) for frame in robot.frames])


def _motion_in(rot, pos, w, v):
    """A spatial motion (w, v) at the parent's origin in its axes, at the frame's origin in its axes."""
    return sc.apply_t(rot, w), sc.apply_t(rot, sc.add(v, sc.cross(w, pos)))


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


def _forward_pass(robot: Robot, placements, qd, qdd, gravity):
    """Each frame's spatial velocity and acceleration (angular, linear) in its own axes, the base accelerating at
    -gravity (3,); qdd may be Python zeros (the bias torque)."""
    motion = []
    for frame, (rot, pos, s) in zip(robot.frames, placements):
        if frame.parent < 0:
            (wp, vp), (ap_w, ap_v) = ((0, 0, 0), (0, 0, 0)), ((0, 0, 0), sc.scale(gravity, -1))
        else:
            (wp, vp), (ap_w, ap_v) = motion[frame.parent]
        w, v = _motion_in(rot, pos, wp, vp)
        aw, av = _motion_in(rot, pos, ap_w, ap_v)
        if s is not None:
            j = frame.joint
            sw, sv = sc.scale(s[0], qd[j]), sc.scale(s[1], qd[j])
            aw = sc.add(aw, sc.scale(s[0], qdd[j]), sc.cross(w, sw))
            av = sc.add(av, sc.scale(s[1], qdd[j]), sc.cross(w, sv), sc.cross(v, sw))
            w, v = sc.add(w, sw), sc.add(v, sv)
        motion.append(sc.materialize(((w, v), (aw, av))))
    return motion


def _parts(body):
    """A body's 10 parameters (scalars) as mass, first moment (3) and inertia (6, ``sc.sym_apply``'s order)."""
    return body[0], body[1:4], body[4:10]


def _body_force(pi_body, velocity, acceleration):
    """The spatial force (moment, force) I a + v x* I v of one body, (3,), (3,), at its frame's origin; pi_body its
    10 parameters as scalars (Python numbers for the regressor's unit columns)."""
    (w, v), (aw, av) = velocity, acceleration
    m, h, inertia = _parts(pi_body)
    n, f = sc.add(sc.sym_apply(inertia, w), sc.cross(h, v)), sc.add(sc.scale(v, m), sc.cross(w, h))
    na, fa = sc.add(sc.sym_apply(inertia, aw), sc.cross(h, av)), sc.add(sc.scale(av, m), sc.cross(aw, h))
    return sc.add(na, sc.cross(w, n), sc.cross(v, f)), sc.add(fa, sc.cross(w, f))


def _to_parent(rot, pos, n, f):
    """A spatial force (n, f) at a frame's origin in its axes, at its parent's origin in the parent's axes."""
    fp = sc.apply(rot, f)
    return sc.add(sc.apply(rot, n), sc.cross(pos, fp)), fp


def as_bodies(robot: Robot, pi):
    """pi (10 nbody,) or (nbody, 10) as (nbody, 10)."""
    return pi.reshape(robot.nbody, 10)


def _gravity(robot: Robot, gravity) -> tuple:
    return _constants(robot.gravity) if gravity is None else tuple(gravity[i] for i in range(3))


def _body_rows(pi) -> list[tuple]:
    return [tuple(pi[b, k] for k in range(10)) for b in range(pi.shape[0])]


def _stack(values, dtype):
    return jnp.stack([sc.as_array(x, dtype) for x in values])


def _stack_rows(rows, dtype):
    """Rows of scalars as an array (len(rows), len(rows[0]))."""
    return jnp.stack([_stack(row, dtype) for row in rows])


def _rnea(robot: Robot, placements, pi, qd, qdd, gravity) -> list:
    """tau as nv scalars."""
    motion = _forward_pass(robot, placements, qd, qdd, gravity)
    bodies, rows = _body_of_frame(robot), _body_rows(pi)
    forces = [_body_force(rows[bodies[i]], *motion[i]) if i in bodies else ((0, 0, 0), (0, 0, 0))
              for i in range(len(robot.frames))]
    tau = [0] * robot.nv
    for i in reversed(range(len(robot.frames))):
        frame, (rot, pos, s), (n, f) = robot.frames[i], placements[i], forces[i]
        if s is not None:
            tau[frame.joint] = sc.add_all(sc.dot(s[0], n), sc.dot(s[1], f))
        if frame.parent >= 0:
            n_parent, f_parent = _to_parent(rot, pos, n, f)
            n_up, f_up = forces[frame.parent]
            forces[frame.parent] = sc.materialize((sc.add(n_up, n_parent), sc.add(f_up, f_parent)))
    return tau


def inverse_dynamics(robot: Robot, pi, q, qd, qdd, gravity=None):
    """tau (nv,) of the tree with inertial parameters pi (nbody, 10) at q, qd, qdd; gravity (3,) m/s^2 in the
    world frame, default the robot's (zeros: no gravity)."""
    placements = _placements(robot, q)
    return _stack(_rnea(robot, placements, pi, qd, qdd, _gravity(robot, gravity)), q.dtype)


def _subspaces(robot: Robot, placements) -> list[dict]:
    """For each frame, the motion subspace of each joint on its path to the root, in the frame's axes:
    {joint: (angular (3,), linear (3,))}."""
    below = []
    for frame, (rot, pos, s) in zip(robot.frames, placements):
        inherited = {} if frame.parent < 0 else below[frame.parent]
        here = {j: _motion_in(rot, pos, *sj) for j, sj in inherited.items()}
        if s is not None:
            here[frame.joint] = s
        below.append(here)
    return below


def inertial_regressor(robot: Robot, q, qd, qdd, gravity=None):
    """Y (nv, 10 nbody) with Y @ pi.ravel() = inverse_dynamics(robot, pi, ...) (``regressor_rows`` stacked)."""
    return _stack_rows(regressor_rows(robot, q, qd, qdd, gravity), q.dtype)


def torque_columns(robot: Robot, pis, q, qd, qdd, gravity=None):
    """(nv, k): column j the torque of inertial parameters pis[:, j], pis (10 nbody, k); Y @ pis with each of Y's
    entries scaling a row of pis, its structural zeros skipped (elementwise: no matrix product)."""
    rows = regressor_rows(robot, q, qd, qdd, gravity)
    columns = [pis[c] for c in range(pis.shape[0])]
    return jnp.stack([jnp.broadcast_to(sc.as_array(sc.add_all(*map(sc.mul, row, columns)), q.dtype),
                                       pis.shape[1:]) for row in rows])


def regressor_rows(robot: Robot, q, qd, qdd, gravity=None) -> list[list]:
    """Y as nv rows of 10 nbody scalars (Python zeros where a joint is not on a body's path), Y @ pi.ravel() =
    inverse_dynamics(robot, pi, ...): a joint's row takes from each body below it its motion subspace, in the
    body's axes, dotted with the body's force regressor (6, 10) (each column the force at a unit parameter)."""
    placements = _placements(robot, q)
    motion = _forward_pass(robot, placements, qd, qdd, _gravity(robot, gravity))
    units = [tuple(1 if k == c else 0 for k in range(10)) for c in range(10)]
    rows = [[0] * (10 * robot.nbody) for _ in range(robot.nv)]
    below = _subspaces(robot, placements)
    for b, i in enumerate(robot.body_frames):
        columns = [_body_force(unit, *motion[i]) for unit in units]
        for j, (sw, sv) in below[i].items():
            for c, (n, f) in enumerate(columns):
                rows[j][10 * b + c] = sc.add_all(sc.dot(sw, n), sc.dot(sv, f))
    return rows


def _moved(body, rot, pos):
    """A body's 10 parameters (scalars) about the parent's origin in its axes, from those about its frame's origin:
    the frame has axes rot and origin pos in the parent. I' = R I R^T + m (|p|^2 1 - p p^T) + 2 (p.h') 1
    - p h'^T - h' p^T with h' = R h, the first moment about the parent's origin then m p + h'."""
    m, h, inertia = _parts(body)
    h_rot = sc.apply(rot, h)
    r_i = tuple(sc.sym_apply(inertia, row) for row in rot)  # rows of R I (I symmetric)
    ph, pp = sc.dot(pos, h_rot), sc.dot(pos, pos)
    upper = []
    for r, c in ((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2)):
        shifted = sc.sub(sc.mul(m, sc.sub(pp if r == c else 0, sc.mul(pos[r], pos[c]))),
                         sc.add_all(sc.mul(pos[r], h_rot[c]), sc.mul(h_rot[r], pos[c])))
        upper.append(sc.add_all(sc.dot(r_i[r], rot[c]), shifted, sc.mul(2, ph) if r == c else 0))
    return (m, *sc.add(sc.scale(pos, m), h_rot), *upper)


def _crba(robot: Robot, placements, pi) -> list[list]:
    """M as nv rows of nv scalars, by the composite-rigid-body algorithm: each frame's composite inertia (its
    subtree's, as 10 parameters about its origin), the force I^c S of its joint's unit motion carried up to the
    root, each joint on the way taking its share."""
    bodies, rows_pi = _body_of_frame(robot), _body_rows(pi)
    composite = [rows_pi[bodies[i]] if i in bodies else (0,) * 10 for i in range(len(robot.frames))]
    for i in reversed(range(len(robot.frames))):
        parent = robot.frames[i].parent
        if parent >= 0:
            composite[parent] = sc.materialize(sc.add(composite[parent], _moved(composite[i], *placements[i][:2])))
    rows = [[0] * robot.nv for _ in range(robot.nv)]
    for i, frame in enumerate(robot.frames):
        s = placements[i][2]
        if s is None:
            continue
        m, h, inertia = _parts(composite[i])
        n = sc.add(sc.sym_apply(inertia, s[0]), sc.cross(h, s[1]))
        f = sc.add(sc.scale(s[1], m), sc.cross(s[0], h))
        k = i
        while k >= 0:
            up, (rot, pos, sk) = robot.frames[k], placements[k]
            if sk is not None:
                rows[up.joint][frame.joint] = rows[frame.joint][up.joint] = sc.add_all(sc.dot(sk[0], n),
                                                                                         sc.dot(sk[1], f))
            # not materialized: each transported force feeds two sums, and XLA's fusion recomputing it there
            # ran the Panda's Monte Carlo faster on a CPU than a kernel each (benchmarks/README.md)
            n, f = _to_parent(rot, pos, n, f)
            k = up.parent
    return rows


def mass_matrix(robot: Robot, pi, q):
    """M(q) (nv, nv) by the composite-rigid-body algorithm (``_crba``)."""
    return _stack_rows(_crba(robot, _placements(robot, q), pi), q.dtype)


def bias_torque(robot: Robot, pi, q, qd):
    """C(q, qd) qd + G(q), (nv,): inverse dynamics at qdd = 0."""
    return inverse_dynamics(robot, pi, q, qd, (0,) * robot.nv)


def gravity_torque(robot: Robot, pi, q):
    """G(q), (nv,)."""
    return inverse_dynamics(robot, pi, q, (0,) * robot.nv, (0,) * robot.nv)


def mass_and_bias(robot: Robot, pi, q, qd):
    """(M(q) as nv rows of nv scalars, C(q, qd) qd + G(q) (nv,)), the frames placed once."""
    placements = _placements(robot, q)
    zeros = (0,) * robot.nv
    return _crba(robot, placements, pi), _stack(_rnea(robot, placements, pi, qd, zeros, _gravity(robot, None)),
                                                q.dtype)


def forward_dynamics(robot: Robot, pi, q, qd, tau):
    """qdd (nv,) = M(q)^-1 (tau - C(q, qd) qd - G(q))."""
    m, bias = mass_and_bias(robot, pi, q, qd)
    return jnp.linalg.solve(_stack_rows(m, q.dtype), tau - bias)


def poses(robot: Robot, q):
    """Each frame's axes (nframes, 3, 3) and origin (nframes, 3) in the world frame."""
    rots, origins = [], []
    for frame, (rot, pos, _) in zip(robot.frames, _placements(robot, q)):
        if frame.parent >= 0:
            rot, pos = sc.matmul(rots[frame.parent], rot), sc.add(origins[frame.parent],
                                                                 sc.apply(rots[frame.parent], pos))
        rots.append(rot)
        origins.append(pos)
    return (jnp.stack([_stack_rows(rot, q.dtype) for rot in rots]),
            _stack_rows(origins, q.dtype))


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
