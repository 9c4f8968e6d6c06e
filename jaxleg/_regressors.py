"""Linear-in-parameters forms of the dynamics: tau = Y(q, qd, qdd) theta.

Two parametrisations:

* the 20 inertial parameters, per link (upper then lower), about the link
  frame's origin and in the link frame, in the order
  ``m, m cx, m cy, m cz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz``;
* the paper's 5 CoM parameters theta' = (Lc1^2, Lc1, Lc2^2, Lc2, 1), Lc being
  each link's CoM distance along its own z axis, scaled by a nominal leg.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxleg import _dynamics, _inertia, _kinematics, _linalg, _newton_euler
from jaxleg._dims import BODY_PARAMS, LEG
from jaxleg._params import LegParams, replace_unchecked
from jaxleg._types import ComBasis, ComParameters, ComRegressor, InertialRegressor, Joints, Key, Regressor

N_COM = LEG.com_params
COM_NAMES = ("a", "b", "c", "d", "e")


def _inertial_lagrangian(p: LegParams, pi: jax.Array, q: Joints, qd: Joints) -> jax.Array:
    """L = K - P written linearly in the inertial parameters pi (20,).

    Per link, with v_o the frame origin's velocity in the link frame and w the
    link-frame angular velocity: K = 1/2 m v_o.v_o + v_o.(w x m c) + 1/2 w.I_o w
    and P = -g.(m o + R m c). Only p's lengths and gravity are used.
    """
    rot, origins, origins_dot, omega = _kinematics.link_velocities(p, q, qd)
    total = jnp.zeros((), q.dtype)
    for link in range(LEG.bodies):
        mass, first, i_origin = _inertia.unpack_link(pi[BODY_PARAMS * link:BODY_PARAMS * (link + 1)])
        v = _linalg.matmul(rot[link].T, origins_dot[link])
        w = omega[link]
        kinetic = 0.5 * mass * _linalg.dot(v, v) + _linalg.dot(v, jnp.cross(w, first)) + 0.5 * _linalg.dot(w, _linalg.matmul(i_origin, w))
        potential = -_linalg.dot(p.gravity, mass * origins[link] + _linalg.matmul(rot[link], first))
        total = total + kinetic - potential
    return total


def inertial_regressor(p: LegParams, q: Joints, qd: Joints, qdd: Joints) -> InertialRegressor:
    """Y (4, 20) with inverse_dynamics(p, q, qd, qdd) == Y @ _inertia.inertial_parameters(p).

    Depends on p only through its lengths and gravity.
    """
    def tau(pi):
        return _dynamics.euler_lagrange(lambda q, qd: _inertial_lagrangian(p, pi, q, qd), q, qd, qdd)
    return jax.jacfwd(tau)(jnp.zeros(_inertia.N_INERTIAL, q.dtype))


def com_parameters(p: LegParams) -> ComParameters:
    """The paper's theta' = (Lc1^2, Lc1, Lc2^2, Lc2, 1), (5,) in m^2, m, m^2, m, 1."""
    lc = p.com[..., 2]
    return jnp.stack([lc[..., 0]**2, lc[..., 0], lc[..., 1]**2, lc[..., 1], jnp.ones_like(lc[..., 0])],
                     axis=-1)


def com_basis(p_nom: LegParams) -> ComBasis:
    """T (20, 5) with inertial_parameters(p) == T @ theta, theta = com_parameters(p) / com_parameters(p_nom),
    for every leg p that shares p_nom's masses, inertias and lateral CoM offsets.

    The inertial parameters are quadratic in each link's CoM distance Lc, so
    their values at Lc = 0 and +-1 m give T exactly (to rounding).
    """
    def pi_of(lc):
        return _inertia.inertial_parameters(replace_unchecked(p_nom, com=p_nom.com.at[:, 2].set(lc)))
    # Quadratic f: coefficients f(0), (f(1) - f(-1)) / 2, (f(1) + f(-1)) / 2 - f(0). Five evaluations
    # compile in a third of nested jacfwd's time.
    points = jnp.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]], p_nom.com.dtype)
    const, plus1, minus1, plus2, minus2 = jax.vmap(pi_of)(points)
    basis = jnp.stack([0.5 * (plus1 + minus1) - const, 0.5 * (plus1 - minus1),
                       0.5 * (plus2 + minus2) - const, 0.5 * (plus2 - minus2), const], axis=1)
    return basis * com_parameters(p_nom)


def com_regressor(p_nom: LegParams, q: Joints, qd: Joints, qdd: Joints) -> ComRegressor:
    """The paper's Phi' = Phi(p_nom) diag(theta'(p_nom)), (4, 5).

    For any leg p_true that differs from p_nom only in its CoM distances,
    inverse_dynamics(p_true, ...) == com_regressor(p_nom, ...) @ theta with
    theta = com_parameters(p_true) / com_parameters(p_nom), all ones for p_nom.
    The constant column (e) is the torque of p_nom with both CoMs moved onto
    the joint origins' xy plane: masses at the joints plus the rotational
    inertia about the CoM and any lateral CoM offset.
    """
    return _linalg.matmul(_newton_euler.inertial_regressor_ne(p_nom, q, qd, qdd), com_basis(p_nom))


# The leg's base parameters (Gautier and Khalil's regrouping): the 16 combinations of the 20 that joint torques
# identify, each named after the parameter it keeps, the other four folded in. upper.m moves no joint (link 1
# turns about the fixed hip); lower.m, lower.mcy and lower.Izz enter only as below (the knee turns about y,
# L1 = upper_length). Checked against the regrouping computed from the leg's regressor (jaxleg.robot.base_parameters).
BASE_COLUMNS = (1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 13, 14, 15, 16, 17, 18)  # indices into the 20 inertial parameters
BASE_NAMES = ("upper.mcx", "upper.mcy + lower.mcy", "upper.mcz + L1 lower.m", "upper.Ixx + L1^2 lower.m + lower.Izz",
              "upper.Ixy", "upper.Iyy + L1^2 lower.m", "upper.Ixz", "upper.Iyz - L1 lower.mcy", "upper.Izz + lower.Izz",
              "lower.mcx", "lower.mcz", "lower.Ixx - lower.Izz", "lower.Ixy", "lower.Iyy", "lower.Ixz", "lower.Iyz")
# (base parameter, folded inertial parameter, coefficient sign, power of L1)
_FOLDED = ((1, 12, 1, 0), (2, 10, 1, 1), (3, 10, 1, 2), (3, 19, 1, 0), (5, 10, 1, 2), (7, 12, -1, 1), (8, 19, 1, 0),
           (11, 19, -1, 0))


def base_map(p_nom: LegParams) -> jax.Array:
    """R (16, 20) with theta_b = R @ pi the leg's base parameters (BASE_NAMES, kg m or kg m^2) on p_nom's upper
    length; R @ base_selection() = identity, and Y[:, BASE_COLUMNS] @ R @ pi = Y @ pi for every state."""
    length = p_nom.upper_length
    r = base_selection(length.dtype).T
    for row, column, sign, power in _FOLDED:
        r = r.at[row, column].set(sign * length ** power)
    return r


def base_selection(dtype=None) -> jax.Array:
    """S (20, 16): the model basis of the "base" parametrisation, pi = S theta_b (the folded parameters zero), whose
    torques are those of every pi with R pi = theta_b."""
    return jnp.eye(_inertia.N_INERTIAL, dtype=dtype)[:, list(BASE_COLUMNS)]


N_FRICTION = 8  # viscous b_j and Coulomb f_j per joint


def friction_regressor(qd: Joints, friction_velocity) -> Regressor:
    """Columns (4, 8) for joint friction tau_f = b qd + f tanh(qd / v): [diag(qd), diag(tanh(qd / v))].

    The same smooth Coulomb model as ``PlantEffects`` (v = friction_velocity, rad/s).
    """
    return jnp.concatenate([jnp.diag(qd), jnp.diag(jnp.tanh(qd / friction_velocity))], axis=1)


class Identifiability(NamedTuple):
    """Which combinations of the 20 inertial parameters the torques determine."""

    rank: jax.Array  # () numerical rank of the stacked regressor
    singular_values: jax.Array  # (20,) descending, N m per unit parameter
    base: jax.Array  # (20, 20) right singular vectors; rows [:rank] span the identifiable combinations


Q_Y_MAX, QD_MAX, QDD_MAX = 1.2, 3.0, 10.0  # rad, rad/s, rad/s^2: the ranges of random_states


def random_states(key: Key, n: int, dtype=None, *, q_y_max: float = Q_Y_MAX):
    """n random (q, qd, qdd), each (n, 4), with |q_y_hip| <= q_y_max rad, away from gimbal lock,
    |qd| <= QD_MAX and |qdd| <= QDD_MAX."""
    dtype = jnp.zeros(()).dtype if dtype is None else dtype
    kq, kqd, kqdd = jax.random.split(key, 3)
    limit = jnp.array([jnp.pi, q_y_max, jnp.pi, jnp.pi], dtype)
    q = jax.random.uniform(kq, (n, 4), dtype, -1.0, 1.0) * limit
    qd = jax.random.uniform(kqd, (n, 4), dtype, -QD_MAX, QD_MAX)
    qdd = jax.random.uniform(kqdd, (n, 4), dtype, -QDD_MAX, QDD_MAX)
    return q, qd, qdd


def identifiability(p: LegParams, key: Key, n_samples: int = 200) -> Identifiability:
    """Numerical rank and base parameters of the 20-parameter regressor.

    Stacks Y over n_samples random states (see ``random_states``), takes its SVD,
    and counts singular values above max(shape) * eps * s_max.
    """
    q, qd, qdd = random_states(key, n_samples, p.mass.dtype)
    y = jax.vmap(_newton_euler.inertial_regressor_ne, in_axes=(None, 0, 0, 0))(p, q, qd, qdd).reshape(-1, _inertia.N_INERTIAL)
    _, s, vt = jnp.linalg.svd(y, full_matrices=True)
    tol = max(y.shape) * jnp.finfo(y.dtype).eps * s[0]
    return Identifiability(rank=jnp.sum(s > tol), singular_values=s, base=vt)
