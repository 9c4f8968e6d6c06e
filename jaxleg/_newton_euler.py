"""Fast dynamics: recursive Newton-Euler over a kinematic tree, for the leg and for any robot.

The Lagrangian functions in ``_dynamics`` are the reference; these compute the same quantities with
``_tree``'s recursions, written in scalars: no automatic differentiation, no scatter, and under ``vmap``
every operation elementwise over the legs (on a CPU each level of a recursion computed once,
``_scalar.materialize``; on a GPU fused freely). p is a
``LegParams``, whose leg runs on its tree (``_robot.leg_tree``: the hip's three hinges at one point, the
knee at (0, 0, L1) in the upper link's frame, L1 and gravity p's traced values), or a robot's
``RobotParams``. They are what the plant, controllers and estimators use, tested against the Lagrangian
reference, MuJoCo C and Pinocchio to 1e-9 in float64, and the leg against its hand-written scalar form
(``tests/leg_scalar.py``, the fast path before the leg became a tree).

Shapes: q, qd, qdd, tau (nv,), the leg's nv = 4; pi (10 nbody,), the leg's 20 (``inertial_parameters``).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxleg import _dynamics, _inertia, _linalg, _tree
from jaxleg._params import LegParams
from jaxleg._robot import Robot, RobotParams, leg_tree
from jaxleg._scalar import add_all as _sum, materialize
from jaxleg._types import Inertial, InertialRegressor, Joints, MassMatrix


def tree_of(p: LegParams) -> Robot:
    """The tree p's dynamics run on: a ``RobotParams``' robot, a leg's ``leg_tree``."""
    return p.robot if isinstance(p, RobotParams) else leg_tree(p)


def inverse_dynamics_pi(p: LegParams, pi: Inertial, q: Joints, qd: Joints,
                        qdd: Joints) -> jax.Array:
    """tau (nv,) N m of p's tree with inertial parameters pi (10 nbody,): p gives the structure (the leg's
    length and gravity), pi the inertials."""
    robot = tree_of(p)
    return _tree.inverse_dynamics(robot, _tree.as_bodies(robot, pi), q, qd, qdd)


def inverse_dynamics_ne(p: LegParams, q: Joints, qd: Joints, qdd: Joints) -> Joints:
    """Fast ``inverse_dynamics``: tau (nv,) N m."""
    return inverse_dynamics_pi(p, _inertia.inertial_parameters(p), q, qd, qdd)


def torque_columns(p: LegParams, pis: jax.Array, q: Joints, qd: Joints, qdd: Joints) -> jax.Array:
    """(nv, k) N m: column j the torque of inertial parameters pis[:, j], pis (10 nbody, k).

    tau is linear in pi, so with pis = B this is the regressor of theta in pi = B theta.
    """
    return _tree.torque_columns(tree_of(p), pis, q, qd, qdd)


def inertial_regressor_ne(p: LegParams, q: Joints, qd: Joints, qdd: Joints) -> InertialRegressor:
    """Fast ``inertial_regressor``: Y (nv, 10 nbody), Y @ pi = tau."""
    return _tree.inertial_regressor(tree_of(p), q, qd, qdd)


def bias_torque_ne(p: LegParams, q: Joints, qd: Joints) -> Joints:
    """Fast ``bias_torque``: C(q, qd) qd + G(q), (nv,) N m."""
    robot = tree_of(p)
    return _tree.bias_torque(robot, _tree.as_bodies(robot, _inertia.inertial_parameters(p)), q, qd)


def mass_matrix_pi(p: LegParams, pi: Inertial, q: Joints) -> jax.Array:
    """M(q) (nv, nv) kg m^2 of p's tree with inertial parameters pi (10 nbody,)."""
    robot = tree_of(p)
    return _tree.mass_matrix(robot, _tree.as_bodies(robot, pi), q)


def mass_matrix_ne(p: LegParams, q: Joints) -> MassMatrix:
    """Fast ``mass_matrix``: M(q) (nv, nv) kg m^2."""
    return mass_matrix_pi(p, _inertia.inertial_parameters(p), q)


def forward_dynamics_ne(p: LegParams, q: Joints, qd: Joints, tau: Joints,
                        armature: Joints | None = None) -> Joints:
    """Fast ``forward_dynamics``: qdd (nv,), NaN where M is singular (the leg's gimbal lock): a Cholesky pivot
    at or below ``_dynamics.pivot_floor`` of M's largest diagonal entry.

    ``armature`` (nv,) kg m^2, if given, is added to M's diagonal (rotor inertia).
    """
    robot = tree_of(p)
    rows, bias = _tree.mass_and_bias(robot, _tree.as_bodies(robot, _inertia.inertial_parameters(p)), q, qd)
    if armature is not None:
        rows = [[_sum(x, armature[i]) if i == j else x for j, x in enumerate(row)] for i, row in enumerate(rows)]
    qdd, pivot = _linalg.cholesky_solve(rows, tau - bias, stage=materialize)
    largest = functools.reduce(jnp.maximum, [rows[i][i] for i in range(len(rows))])
    return jnp.where(pivot > _dynamics.pivot_floor(largest), qdd, jnp.nan)


def momentum_pi(p: LegParams, pi: jax.Array, q: Joints, qd: Joints) -> jax.Array:
    """Generalised momentum dK/dqd = M(q) qd, (4,) N m s, for inertial parameters pi."""
    return _linalg.matmul(mass_matrix_pi(p, pi, q), qd)


def momentum_free_torque_pi(p: LegParams, pi: jax.Array, q: Joints, qd: Joints) -> jax.Array:
    """n(q, qd) = tau - d/dt(M qd) = G(q) - C(q, qd)^T qd, (4,) N m: what needs no acceleration."""
    dp_dq_qd = jax.jvp(lambda q: momentum_pi(p, pi, q, qd), (q,), (qd,))[1]
    return inverse_dynamics_pi(p, pi, q, qd, jnp.zeros_like(q)) - dp_dq_qd
