"""Fast dynamics: Newton-Euler in the inertial parameters, one forward derivative deep.

The Lagrangian functions in ``_dynamics`` are the reference; these compute the
same quantities with one ``jax.jvp`` of the joint velocities (for the link
accelerations) and one linear transpose (for J^T), instead of nested second and
third derivatives, so they compile in a fraction of the time and run several
times faster. They are what the plant, the controllers and the estimators use.

Per link, with world-frame angular velocity w, acceleration alpha, frame-origin
acceleration a, first moment h = R m c and inertia about the origin
I = R I_o R^T, the wrench the joints must supply about the link origin is
f = m (a - g) + alpha x h + w x (w x h) and n = I alpha + w x (I w) + h x (a - g);
tau = sum over links of J_o^T f + J_w^T n (virtual power).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxleg import _dynamics, _inertia, _kinematics
from jaxleg._params import LegParams, replace_unchecked


def _velocities(p: LegParams, q: jax.Array, qd: jax.Array):
    """World angular velocities (2, 3) rad/s and frame-origin velocities (2, 3) m/s."""
    rot, origins = _kinematics.link_frames(p, q)
    z = jnp.zeros(3, q.dtype).at[2].set(1.0)
    rz_q1 = _kinematics._rot(2, q[0])
    axes = jnp.stack([z, -rz_q1[:, 1], (rz_q1 @ _kinematics._rot(1, -q[1]))[:, 0], rot[0][:, 1]])
    w1 = axes[:3].T @ qd[:3]
    w2 = w1 + axes[3] * qd[3]
    v2 = jnp.cross(w1, origins[1])
    return jnp.stack([w1, w2]), jnp.stack([jnp.zeros_like(v2), v2])


def inverse_dynamics_pi(p: LegParams, pi: jax.Array, q: jax.Array, qd: jax.Array,
                        qdd: jax.Array) -> jax.Array:
    """tau (4,) N m of the leg whose 20 inertial parameters are pi; p gives lengths and gravity."""
    rot, _ = _kinematics.link_frames(p, q)
    vel = lambda q, qd: _velocities(p, q, qd)
    (w, _), (alpha, acc) = jax.jvp(vel, (q, qd), (qd, qdd))
    links = pi.reshape(2, 10)
    mass, first = links[:, 0], links[:, 1:4]
    i_link = jax.vmap(_inertia.unpack_link)(links)[2]
    h = jnp.einsum("lij,lj->li", rot, first)
    inertia = jnp.einsum("lij,ljk,lmk->lim", rot, i_link, rot)
    acc_g = acc - p.gravity
    force = mass[:, None] * acc_g + jnp.cross(alpha, h) + jnp.cross(w, jnp.cross(w, h))
    iw = jnp.einsum("lij,lj->li", inertia, w)
    moment = jnp.einsum("lij,lj->li", inertia, alpha) + jnp.cross(w, iw) + jnp.cross(h, acc_g)
    _, transpose = jax.vjp(lambda qd: vel(q, qd), qd)
    return transpose((moment, force))[0]


def inverse_dynamics_ne(p: LegParams, q: jax.Array, qd: jax.Array, qdd: jax.Array) -> jax.Array:
    """Fast ``inverse_dynamics``: tau (4,) N m."""
    return inverse_dynamics_pi(p, _inertia.inertial_parameters(p), q, qd, qdd)


def inertial_regressor_ne(p: LegParams, q: jax.Array, qd: jax.Array, qdd: jax.Array) -> jax.Array:
    """Fast ``inertial_regressor``: Y (4, 20), exact because tau is linear in pi."""
    zero = jnp.zeros(_inertia.N_INERTIAL, q.dtype)
    return jax.jacfwd(lambda pi: inverse_dynamics_pi(p, pi, q, qd, qdd))(zero)


def bias_torque_ne(p: LegParams, q: jax.Array, qd: jax.Array) -> jax.Array:
    """Fast ``bias_torque``: C(q, qd) qd + G(q), (4,) N m."""
    return inverse_dynamics_ne(p, q, qd, jnp.zeros_like(q))


def mass_matrix_ne(p: LegParams, q: jax.Array) -> jax.Array:
    """Fast ``mass_matrix``: M(q) (4, 4) kg m^2, one unit acceleration per column."""
    weightless = replace_unchecked(p, gravity=jnp.zeros_like(p.gravity))
    pi = _inertia.inertial_parameters(p)
    zero = jnp.zeros_like(q)
    return jax.jacfwd(lambda qdd: inverse_dynamics_pi(weightless, pi, q, zero, qdd))(zero)


def cholesky_solve_4(m: jax.Array, b: jax.Array):
    """Solve m x = b for a symmetric positive definite (4, 4) m by an unrolled Cholesky.

    Plain scalar arithmetic (no LAPACK call), so it fuses under vmap on any
    backend. Returns (x (4,), smallest pivot L_ii^2).
    """
    n = 4
    low = [[None] * n for _ in range(n)]
    for j in range(n):
        d = m[j, j] - sum(low[j][k] ** 2 for k in range(j))
        low[j][j] = jnp.sqrt(d)
        for i in range(j + 1, n):
            low[i][j] = (m[i, j] - sum(low[i][k] * low[j][k] for k in range(j))) / low[j][j]
    y = [None] * n
    for i in range(n):
        y[i] = (b[i] - sum(low[i][k] * y[k] for k in range(i))) / low[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(low[k][i] * x[k] for k in range(i + 1, n))) / low[i][i]
    pivots = jnp.stack([low[i][i] for i in range(n)]) ** 2
    return jnp.stack(x), jnp.min(pivots)


def forward_dynamics_ne(p: LegParams, q: jax.Array, qd: jax.Array, tau: jax.Array) -> jax.Array:
    """Fast ``forward_dynamics``: qdd (4,) rad/s^2, NaN where M is singular (gimbal lock)."""
    m = mass_matrix_ne(p, q)
    qdd, pivot = cholesky_solve_4(m, tau - bias_torque_ne(p, q, qd))
    return jnp.where(pivot > _dynamics.singular_pivot_threshold(m), qdd, jnp.nan)
