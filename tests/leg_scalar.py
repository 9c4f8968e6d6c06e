"""The leg's hand-written Newton-Euler dynamics in scalars: a test oracle for the tree the leg runs on
(``jaxleg._robot.leg_tree``), written for this leg alone (the library's fast path until the leg became a tree).

Each link's quantities are in its own frame, about its origin (the hip for link 1,
the knee for link 2), where its inertial parameters are constants. Link 1's frame
is R1 = Rz(q1) Ry(-q2) Rx(q3); there the hip's axes are u1 = R1^T z =
(s2, c2 s3, c2 c3), u2 = (0, -c3, s3) and u3 = x, the knee's axis is y and the knee
is at d = (0, 0, L1). Link 2's frame is R2 = R1 Q, Q = Ry(q4). Per link, with
angular velocity w, acceleration alpha, origin acceleration a, first moment h = m c
and inertia I about the origin, the joints supply f = m (a - g) + alpha x h +
w x (w x h) and n = I alpha + w x (I w) + h x (a - g); tau_4 = y . n2 and, carrying
the knee's wrench to the hip, tau_1..3 = u_i . (n1 + Q n2 + d x Q f2). The mass
matrix's hip block is u_i^T (I1 + Q I2' Q^T) u_j with I2' the lower link's inertia
about the hip; the rest is the knee's column.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxleg import _inertia
from jaxleg._dims import BODY_PARAMS, LEG
from jaxleg._params import LegParams
from jaxleg._scalar import add as _add, add_all as _sum, cross as _cross, dot as _dot, mul as _mul, scale as _scale
from jaxleg._scalar import sin_cos as _sin_cos, sub as _sub, sym_apply as _sym_apply


class _Link(NamedTuple):
    """One link's inertial parameters about its frame origin, in its frame, as scalars."""

    mass: jax.Array
    first: tuple  # m c, kg m
    inertia: tuple  # (xx, xy, yy, xz, yz, zz) kg m^2


def _links(pi: jax.Array) -> tuple[_Link, _Link]:
    start = lambda body: BODY_PARAMS * body
    return tuple(_Link(pi[start(b)], tuple(pi[start(b) + 1:start(b) + 4]), tuple(pi[start(b) + 4:start(b + 1)]))
                 for b in range(LEG.bodies))


class _Knee(NamedTuple):
    """The rotation Q = Ry(q4) from link 2's frame to link 1's."""

    c: jax.Array
    s: jax.Array

    def up(self, v):
        """Q v: link 2's frame to link 1's."""
        return (_sum(_mul(self.c, v[0]), _mul(self.s, v[2])), v[1], _sub(_mul(self.c, v[2]), _mul(self.s, v[0])))

    def down(self, v):
        """Q^T v: link 1's frame to link 2's."""
        return (_sub(_mul(self.c, v[0]), _mul(self.s, v[2])), v[1], _sum(_mul(self.s, v[0]), _mul(self.c, v[2])))


class _Frames(NamedTuple):
    axes: tuple  # the hip's three axes, link 1's frame
    knee: _Knee
    offset: tuple  # the knee's position, link 1's frame, m
    gravity: tuple  # gravity in link 1's frame, m/s^2


def _frames(p: LegParams, q: jax.Array) -> _Frames:
    sin, cos = _sin_cos(q)
    c1, c2, c3, c4 = (cos[i] for i in range(4))
    s1, s2, s3, s4 = (sin[i] for i in range(4))
    axes = ((s2, c2 * s3, c2 * c3), (0, -c3, s3), (1, 0, 0))
    g = tuple(p.gravity[i] for i in range(3))  # R1^T g = Rx(q3)^T Ry(-q2)^T Rz(q1)^T g
    g = (c1 * g[0] + s1 * g[1], c1 * g[1] - s1 * g[0], g[2])
    g = (c2 * g[0] + s2 * g[2], g[1], c2 * g[2] - s2 * g[0])
    g = (g[0], c3 * g[1] + s3 * g[2], c3 * g[2] - s3 * g[1])
    return _Frames(axes, _Knee(c4, s4), (0, 0, p.upper_length), g)


def _wrench(link: _Link, w, al, acc_g):
    """(f, n) the joint supplies to a link at angular velocity w, acceleration al, origin acceleration less g."""
    h = link.first
    f = _add(_scale(acc_g, link.mass), _cross(al, h), _cross(w, _cross(w, h)))
    n = _add(_sym_apply(link.inertia, al), _cross(w, _sym_apply(link.inertia, w)), _cross(h, acc_g))
    return f, n


def _rnea(fr: _Frames, links, qd, qdd):
    """tau (4,): qdd a sequence of 4 scalars, or of Python zeros for the bias torque."""
    u1, u2, u3 = fr.axes
    w_a = _scale(u1, qd[0])
    w_b = _add(w_a, _scale(u2, qd[1]))
    w1 = _add(w_b, _scale(u3, qd[2]))
    al1 = _add(_scale(u1, qdd[0]), _scale(u2, qdd[1]), _scale(u3, qdd[2]),
               _cross(w_a, _scale(u2, qd[1])), _cross(w_b, _scale(u3, qd[2])))
    knee_rate = (0, qd[3], 0)
    w2 = fr.knee.down(_add(w1, knee_rate))
    al2 = fr.knee.down(_add(al1, (0, qdd[3], 0), _cross(w1, knee_rate)))
    d = fr.offset
    acc_knee = _add(_cross(al1, d), _cross(w1, _cross(w1, d)))
    minus_g = _scale(fr.gravity, -1)
    f1, n1 = _wrench(links[0], w1, al1, minus_g)
    f2, n2 = _wrench(links[1], w2, al2, fr.knee.down(_add(acc_knee, minus_g)))
    hip = _add(n1, fr.knee.up(n2), _cross(d, fr.knee.up(f2)))
    return jnp.stack([_dot(u1, hip), _dot(u2, hip), _dot(u3, hip), n2[1]])


def _mass_matrix(fr: _Frames, links) -> jax.Array:
    """M (4, 4): the hip joints' block from both links' inertia about the hip, the knee's column apart.

    The lower link's inertia about the hip, in its frame, is the parallel-axis transfer of
    its inertia I about the knee (e the knee's position there, h the first moment):
    I + 2 (e.h) 1 - (e h^T + h e^T) + m (|e|^2 1 - e e^T). The knee rate y gives the lower
    link the angular momentum I y + e x (y x h) about the hip.
    """
    upper, lower = links
    e, h, m = fr.knee.down(fr.offset), lower.first, lower.mass
    eh, ee = _dot(e, h), _dot(e, e)
    about_hip = []
    for (r, c), value in zip(_inertia._TRIU, lower.inertia):
        if r == c:
            value = value + 2 * _sub(eh, _mul(e[r], h[r])) + _mul(m, _sub(ee, _mul(e[r], e[r])))
        else:
            value = _sub(value, _sum(_mul(e[r], h[c]), _mul(h[r], e[c]), _mul(m, _mul(e[r], e[c]))))
        about_hip.append(value)
    xx, xy, yy, xz, yz, zz = about_hip  # Q S Q^T, Q about y by q4
    c, s = fr.knee.c, fr.knee.s
    cc, ss, cs = c * c, s * s, c * s
    turned = (cc * xx + 2 * cs * xz + ss * zz, c * xy + s * yz, yy, cs * (zz - xx) + (cc - ss) * xz,
              c * yz - s * xy, ss * xx - 2 * cs * xz + cc * zz)
    hip = tuple(a + b for a, b in zip(upper.inertia, turned))
    y = (0, 1, 0)
    knee_column = fr.knee.up(_add(_sym_apply(lower.inertia, y), _cross(e, _cross(y, h))))
    rows = [[None] * 4 for _ in range(4)]
    for j, axis in enumerate(fr.axes):
        hip_axis = _sym_apply(hip, axis)
        for i in range(j + 1):
            rows[i][j] = rows[j][i] = _dot(fr.axes[i], hip_axis)
        rows[j][3] = rows[3][j] = _dot(axis, knee_column)
    rows[3][3] = lower.inertia[2]
    return jnp.stack([jnp.stack(r) for r in rows])


def inverse_dynamics(p: LegParams, pi: jax.Array, q: jax.Array, qd: jax.Array, qdd: jax.Array) -> jax.Array:
    """tau (4,) N m of the leg whose 20 inertial parameters are pi; p gives the length and gravity."""
    return _rnea(_frames(p, q), _links(pi), qd, qdd)


def mass_matrix(p: LegParams, pi: jax.Array, q: jax.Array) -> jax.Array:
    """M(q) (4, 4) kg m^2 of the leg whose inertial parameters are pi."""
    return _mass_matrix(_frames(p, q), _links(pi))
