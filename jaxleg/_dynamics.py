"""Rigid-body dynamics of the leg from its Lagrangian L = K - P.

All functions take one leg and one state (``jax.vmap`` them for batches), are
pure and dtype-agnostic, and leave the calculus to ``jax.grad``/``jax.jvp``.
Units: q rad, qd rad/s, qdd rad/s^2, tau N m, energies J.

Each also takes a robot's ``RobotParams`` (``robot.params(dtype, pi)``) for p, q of its nv joints: the
energies are then its tree's (``jaxleg.robot.kinetic_energy``, ``potential_energy``) and everything else
follows from them by the same calculus, the Lagrangian reference of ``jaxleg.robot``'s recursive forms.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from jaxleg import _kinematics, _linalg, _tree
from jaxleg._params import LegParams
from jaxleg._robot import RobotParams
from jaxleg._types import Joints, MassMatrix, Scalar

Lagrangian = Callable[[jax.Array, jax.Array], jax.Array]

# Smallest Cholesky pivot of M, relative to M's largest diagonal entry, that
# forward dynamics still trusts; below it the result is NaN (see forward_dynamics).
_PIVOT_RTOL_EPS = 1e4


def kinetic_energy(p: LegParams, q: Joints, qd: Joints) -> Scalar:
    """K = sum over links of 1/2 m v_c.v_c + 1/2 w.I_c w, J."""
    if isinstance(p, RobotParams):
        return _tree.kinetic_energy(p.robot, p.pi, q, qd)
    com = lambda q: _kinematics.forward_kinematics(p, q).com
    v_com = jax.jvp(com, (q,), (qd,))[1]
    omega = _kinematics.link_velocities(p, q, qd)[3]
    return 0.5 * (jnp.sum(p.mass * jnp.sum(v_com**2, -1))
                  + _linalg.einsum("li,lij,lj->", omega, p.inertia, omega))


def potential_energy(p: LegParams, q: Joints) -> Scalar:
    """P = -sum over links of m g.r_c, J."""
    if isinstance(p, RobotParams):
        return _tree.potential_energy(p.robot, p.pi, q)
    com = _kinematics.forward_kinematics(p, q).com
    return -jnp.sum(p.mass * _linalg.matmul(com, p.gravity))


def lagrangian(p: LegParams, q: Joints, qd: Joints) -> Scalar:
    """L = K - P, J."""
    return kinetic_energy(p, q, qd) - potential_energy(p, q)


def euler_lagrange(lag: Lagrangian, q: Joints, qd: Joints, qdd: Joints) -> Joints:
    """d/dt dL/dqd - dL/dq along (q, qd, qdd): the generalised force, (4,)."""
    dl_dqd = jax.grad(lag, argnums=1)
    ddt_dl_dqd = jax.jvp(dl_dqd, (q, qd), (qd, qdd))[1]
    return ddt_dl_dqd - jax.grad(lag, argnums=0)(q, qd)


def inverse_dynamics(p: LegParams, q: Joints, qd: Joints, qdd: Joints) -> Joints:
    """The paper's W(q, qd, qdd) = tau, (4,) N m."""
    return euler_lagrange(lambda q, qd: lagrangian(p, q, qd), q, qd, qdd)


def mass_matrix(p: LegParams, q: Joints) -> MassMatrix:
    """M(q) = d^2 K / d qd^2, (4, 4) kg m^2."""
    zero = jnp.zeros_like(q)
    return jax.hessian(lambda qd: kinetic_energy(p, q, qd))(zero)


def gravity_torque(p: LegParams, q: Joints) -> Joints:
    """G(q) = dP/dq, (4,) N m."""
    return jax.grad(lambda q: potential_energy(p, q))(q)


def coriolis_matrix(p: LegParams, q: Joints, qd: Joints) -> MassMatrix:
    """C(q, qd) in the Christoffel form, (4, 4) N m s.

    C_ij = sum_k 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) qd_k, so that
    dM/dt - 2C is skew-symmetric and C qd is the Coriolis/centripetal torque.
    """
    dm = jax.jacfwd(lambda q: mass_matrix(p, q))(q)  # dm[i, j, k] = dM_ij / dq_k
    return 0.5 * (_linalg.einsum("ijk,k->ij", dm, qd) + _linalg.einsum("ikj,k->ij", dm, qd)
                  - _linalg.einsum("jki,k->ij", dm, qd))


def bias_torque(p: LegParams, q: Joints, qd: Joints) -> Joints:
    """C(q, qd) qd + G(q), (4,) N m: the torque that holds zero acceleration."""
    return inverse_dynamics(p, q, qd, jnp.zeros_like(q))


def forward_dynamics(p: LegParams, q: Joints, qd: Joints, tau: Joints) -> Joints:
    """qdd = M(q)^-1 (tau - C qd - G), (4,) rad/s^2.

    M is factorised by Cholesky. Where M is singular to working precision, at or
    next to the hip's gimbal lock (q_y_hip = +-pi/2, where the z and x hip axes
    align), the result is NaN rather than a silently huge acceleration: a
    pivot below ``1e4 * eps`` of M's largest diagonal entry counts as singular.
    """
    m = mass_matrix(p, q)
    chol = jnp.linalg.cholesky(m)
    rhs = tau - bias_torque(p, q, qd)
    qdd = jax.scipy.linalg.cho_solve((chol, True), rhs)
    trusted = jnp.all(jnp.diagonal(chol) ** 2 > singular_pivot_threshold(m))
    return jnp.where(trusted, qdd, jnp.nan)


def singular_pivot_threshold(m: jax.Array) -> jax.Array:
    """Cholesky pivots of M (L_ii^2) at or below this mean M is singular to working precision."""
    return pivot_floor(jnp.max(jnp.diagonal(m)))


def pivot_floor(largest_diagonal: jax.Array) -> jax.Array:
    """``singular_pivot_threshold`` from M's largest diagonal entry."""
    return _PIVOT_RTOL_EPS * jnp.finfo(largest_diagonal.dtype).eps * largest_diagonal
