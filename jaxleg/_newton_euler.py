"""Fast dynamics: explicit Newton-Euler written in scalars, no automatic differentiation.

The Lagrangian functions in ``_dynamics`` are the reference; these compute the
same quantities in closed form. Every quantity is a tuple of scalar arrays
(a 3-vector is three scalars), so the whole computation is elementwise: XLA
fuses a forward-dynamics evaluation into a few kernels, and under ``vmap`` each
scalar becomes a vector over legs, one fused GPU kernel for the batch. They are
what the plant, controllers and estimators use, tested against the reference to
1e-10 in float64.

Everything is in the world frame, about the link-frame origins (the hip for
link 1, the knee for link 2). The joint axes are a1 = z, a2 = -Rz(q1) y,
a3 = Rz(q1) Ry(-q2) x through the hip and a4 = R1 y through the knee. Per link,
with angular velocity w, acceleration alpha, origin acceleration a, first
moment h = R m c and inertia about the origin I = R I_o R^T, the joints supply
f = m (a - g) + alpha x h + w x (w x h) and n = I alpha + w x (I w) + h x (a - g);
tau_4 = a4 . n2 and, carrying the knee's wrench to the hip,
tau_1..3 = a_i . (n1 + n2 + knee x f2). The mass matrix is sum J^T Phi J over
links, Phi the spatial inertia about the link origin.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxleg import _dynamics, _inertia, _linalg
from jaxleg._params import LegParams
from jaxleg._types import Inertial, InertialRegressor, Joints, MassMatrix


def _add(*vs):
    return tuple(sum(c) for c in zip(*vs))


def _scale(v, s):
    return tuple(c * s for c in v)


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


class _Link(NamedTuple):
    """One link's inertial parameters about its frame origin, link frame, as scalars."""

    mass: jax.Array
    first: tuple  # m c
    inertia: tuple  # (Ixx, Ixy, Iyy, Ixz, Iyz, Izz)

    def apply(self, cols, v):
        """I_world v for I_world = R I_o R^T, R given by its columns."""
        u = tuple(_dot(c, v) for c in cols)
        xx, xy, yy, xz, yz, zz = self.inertia
        iu = (xx * u[0] + xy * u[1] + xz * u[2], xy * u[0] + yy * u[1] + yz * u[2],
              xz * u[0] + yz * u[1] + zz * u[2])
        return _add(_scale(cols[0], iu[0]), _scale(cols[1], iu[1]), _scale(cols[2], iu[2]))

    def first_world(self, cols):
        return _add(_scale(cols[0], self.first[0]), _scale(cols[1], self.first[1]),
                    _scale(cols[2], self.first[2]))


def _links(pi: jax.Array):
    return tuple(_Link(pi[10 * l], tuple(pi[10 * l + 1:10 * l + 4]), tuple(pi[10 * l + 4:10 * l + 10]))
                 for l in range(2))


class _Frames(NamedTuple):
    r1: tuple  # columns of R1
    r2: tuple  # columns of R2
    axes: tuple  # the four world joint axes
    knee: tuple  # m


def _sin_cos(q: Joints):
    """(sin q, cos q), computed once.

    On CPU, XLA would fuse (and so recompute) the sines and cosines into each of the
    dozens of kernels that read them, unvectorised: forward dynamics ran 3.9x slower.
    The optimisation barrier keeps them one vectorised kernel there; GPUs fuse freely.
    """
    def once(q):
        return jax.lax.optimization_barrier((jnp.sin(q), jnp.cos(q)))
    return jax.lax.platform_dependent(q, cpu=once, default=lambda q: (jnp.sin(q), jnp.cos(q)))


def _frames(p: LegParams, q: Joints) -> _Frames:
    sin, cos = _sin_cos(q)
    c1, c2, c3, c4 = (cos[i] for i in range(4))
    s1, s2, s3, s4 = (sin[i] for i in range(4))
    zero, one = jnp.zeros_like(c1), jnp.ones_like(c1)
    a3 = (c1 * c2, s1 * c2, s2)  # column 0 of Rz(q1) Ry(-q2)
    r1y = (-s1 * c3 - c1 * s2 * s3, c1 * c3 - s1 * s2 * s3, c2 * s3)
    r1z = (s1 * s3 - c1 * s2 * c3, -c1 * s3 - s1 * s2 * c3, c2 * c3)
    r2 = (_add(_scale(a3, c4), _scale(r1z, -s4)), r1y, _add(_scale(a3, s4), _scale(r1z, c4)))
    axes = ((zero, zero, one), (s1, -c1, zero), a3, r1y)
    return _Frames((a3, r1y, r1z), r2, axes, _scale(r1z, p.upper_length))


def _rnea(fr: _Frames, links, gravity, qd, qdd):
    a1, a2, a3, a4 = fr.axes
    w_a = _scale(a1, qd[0])
    w_b = _add(w_a, _scale(a2, qd[1]))
    w1 = _add(w_b, _scale(a3, qd[2]))
    w2 = _add(w1, _scale(a4, qd[3]))
    al1 = _add(_scale(a1, qdd[0]), _scale(a2, qdd[1]), _scale(a3, qdd[2]),
               _cross(w_a, _scale(a2, qd[1])), _cross(w_b, _scale(a3, qd[2])))
    al2 = _add(al1, _scale(a4, qdd[3]), _cross(w1, _scale(a4, qd[3])))
    g = tuple(gravity[i] for i in range(3))
    acc2 = _add(_cross(al1, fr.knee), _cross(w1, _cross(w1, fr.knee)))

    def wrench(link: _Link, cols, w, al, acc):
        h = link.first_world(cols)
        acc_g = _add(acc, _scale(g, -1.0))
        f = _add(_scale(acc_g, link.mass), _cross(al, h), _cross(w, _cross(w, h)))
        n = _add(link.apply(cols, al), _cross(w, link.apply(cols, w)), _cross(h, acc_g))
        return f, n
    zero3 = _scale(g, 0.0)
    f1, n1 = wrench(links[0], fr.r1, w1, al1, zero3)
    f2, n2 = wrench(links[1], fr.r2, w2, al2, acc2)
    hip = _add(n1, n2, _cross(fr.knee, f2))
    return jnp.stack([_dot(a1, hip), _dot(a2, hip), _dot(a3, hip), _dot(a4, n2)])


def _mass_matrix(fr: _Frames, links) -> jax.Array:
    upper, lower = links
    axes = fr.axes
    lin = [_cross(a, fr.knee) for a in axes[:3]]  # lower-link origin velocity per unit hip rate
    h2 = lower.first_world(fr.r2)
    i1 = [upper.apply(fr.r1, a) for a in axes[:3]]
    i2 = [lower.apply(fr.r2, a) for a in axes]
    hv = [_cross(h2, v) for v in lin]  # [h]x v
    rows = [[None] * 4 for _ in range(4)]
    for i in range(4):
        for j in range(i, 4):
            value = _dot(axes[i], i2[j])
            if j < 3:
                value = value + _dot(axes[i], i1[j]) + _dot(axes[i], hv[j])
            if i < 3:
                value = value + _dot(axes[j], hv[i])
                if j < 3:
                    value = value + lower.mass * _dot(lin[i], lin[j])
            rows[i][j] = rows[j][i] = value
    return jnp.stack([jnp.stack(r) for r in rows])


def inverse_dynamics_pi(p: LegParams, pi: Inertial, q: Joints, qd: Joints,
                        qdd: Joints) -> jax.Array:
    """tau (4,) N m of the leg whose 20 inertial parameters are pi; p gives lengths and gravity."""
    return _rnea(_frames(p, q), _links(pi), p.gravity, qd, qdd)


def inverse_dynamics_ne(p: LegParams, q: Joints, qd: Joints, qdd: Joints) -> Joints:
    """Fast ``inverse_dynamics``: tau (4,) N m."""
    return inverse_dynamics_pi(p, _inertia.inertial_parameters(p), q, qd, qdd)


def torque_columns(p: LegParams, pis: jax.Array, q: Joints, qd: Joints, qdd: Joints) -> jax.Array:
    """(4, k) N m: column j the torque of the leg whose inertial parameters are pis[:, j], pis (20, k).

    tau is linear in pi, so with pis = B this is the regressor of theta in pi = B theta.
    Only what depends on pi (the wrenches) is batched over the k columns; the frames are not.
    """
    return jax.vmap(lambda pi: inverse_dynamics_pi(p, pi, q, qd, qdd), in_axes=1, out_axes=1)(pis)


def inertial_regressor_ne(p: LegParams, q: Joints, qd: Joints, qdd: Joints) -> InertialRegressor:
    """Fast ``inertial_regressor``: Y (4, 20), exact because tau is linear in pi."""
    return torque_columns(p, jnp.eye(_inertia.N_INERTIAL, dtype=q.dtype), q, qd, qdd)


def bias_torque_ne(p: LegParams, q: Joints, qd: Joints) -> Joints:
    """Fast ``bias_torque``: C(q, qd) qd + G(q), (4,) N m."""
    return inverse_dynamics_ne(p, q, qd, jnp.zeros_like(q))


def mass_matrix_pi(p: LegParams, pi: Inertial, q: Joints) -> jax.Array:
    """M(q) (4, 4) kg m^2 of the leg whose inertial parameters are pi."""
    return _mass_matrix(_frames(p, q), _links(pi))


def mass_matrix_ne(p: LegParams, q: Joints) -> MassMatrix:
    """Fast ``mass_matrix``: M(q) (4, 4) kg m^2."""
    return mass_matrix_pi(p, _inertia.inertial_parameters(p), q)


def forward_dynamics_ne(p: LegParams, q: Joints, qd: Joints, tau: Joints,
                        armature: Joints | None = None) -> Joints:
    """Fast ``forward_dynamics``: qdd (4,) rad/s^2, NaN where M is singular (gimbal lock).

    ``armature`` (4,) kg m^2, if given, is added to M's diagonal (rotor inertia).
    """
    fr, links = _frames(p, q), _links(_inertia.inertial_parameters(p))
    m = _mass_matrix(fr, links)
    if armature is not None:
        m = m + jnp.diag(armature)
    qdd, pivot = _linalg.cholesky_solve(m, tau - _rnea(fr, links, p.gravity, qd, jnp.zeros_like(qd)))
    return jnp.where(pivot > _dynamics.singular_pivot_threshold(m), qdd, jnp.nan)


def momentum_pi(p: LegParams, pi: jax.Array, q: Joints, qd: Joints) -> jax.Array:
    """Generalised momentum dK/dqd = M(q) qd, (4,) N m s, for inertial parameters pi."""
    return _linalg.matmul(mass_matrix_pi(p, pi, q), qd)


def momentum_free_torque_pi(p: LegParams, pi: jax.Array, q: Joints, qd: Joints) -> jax.Array:
    """n(q, qd) = tau - d/dt(M qd) = G(q) - C(q, qd)^T qd, (4,) N m: what needs no acceleration."""
    dp_dq_qd = jax.jvp(lambda q: momentum_pi(p, pi, q, qd), (q,), (qd,))[1]
    return inverse_dynamics_pi(p, pi, q, qd, jnp.zeros_like(q)) - dp_dq_qd
