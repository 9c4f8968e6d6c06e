"""Kinematics of the leg, exactly as the paper's rotation equations.

q = (q_z_hip, q_y_hip, q_x_hip, q_knee), rad. Link 1 rotates as
R1 = Rz(q1) Ry(-q2) Rx(q3) about the hip at the origin and runs along its own
+z axis to the knee at R1 (0, 0, L_upper); link 2 rotates as R2 = R1 Ry(q4)
and runs to the tip at knee + R2 (0, 0, L_lower).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxleg import _linalg
from jaxleg._params import LegParams
from jaxleg._types import Joints, TipJacobian


class Kinematics(NamedTuple):
    """Forward kinematics of one leg (world frame, SI units)."""

    rotations: jax.Array  # (2, 3, 3) link-to-world rotations R1, R2
    knee: jax.Array  # (3,) m
    tip: jax.Array  # (3,) m
    com: jax.Array  # (2, 3) m, world positions of the two centres of mass


def _rot(axis: int, angle: jax.Array) -> jax.Array:
    c, s = jnp.cos(angle), jnp.sin(angle)
    one, zero = jnp.ones_like(c), jnp.zeros_like(c)
    if axis == 0:
        rows = [[one, zero, zero], [zero, c, -s], [zero, s, c]]
    elif axis == 1:
        rows = [[c, zero, s], [zero, one, zero], [-s, zero, c]]
    else:
        rows = [[c, -s, zero], [s, c, zero], [zero, zero, one]]
    return jnp.stack([jnp.stack(r) for r in rows])


def link_frames(p: LegParams, q: Joints) -> tuple[jax.Array, jax.Array]:
    """Link-to-world rotations (2, 3, 3) and link-frame origins (2, 3) in m."""
    r1 = _linalg.matmul(_linalg.matmul(_rot(2, q[0]), _rot(1, -q[1])), _rot(0, q[2]))
    r2 = _linalg.matmul(r1, _rot(1, q[3]))
    knee = r1[:, 2] * p.upper_length
    origins = jnp.stack([jnp.zeros_like(knee), knee])
    return jnp.stack([r1, r2]), origins


def forward_kinematics(p: LegParams, q: Joints) -> Kinematics:
    """Rotations, knee, tip and centre-of-mass positions for joint angles q (4,) rad."""
    rot, origins = link_frames(p, q)
    tip = origins[1] + rot[1, :, 2] * p.lower_length
    com = origins + _linalg.einsum("lij,lj->li", rot, p.com)
    return Kinematics(rotations=rot, knee=origins[1], tip=tip, com=com)


def tip_jacobian(p: LegParams, q: Joints) -> TipJacobian:
    """d tip / d q, (3, 4) m/rad."""
    return jax.jacfwd(lambda q: forward_kinematics(p, q).tip)(q)


def link_velocities(p: LegParams, q: Joints, qd: Joints):
    """Frames and velocities of both links.

    Returns:
      rot (2, 3, 3), origins (2, 3) m, origin velocities (2, 3) m/s in the world
      frame, and angular velocities (2, 3) rad/s in each link's own frame.
    """
    (rot, origins), (rot_dot, origins_dot) = jax.jvp(lambda q: link_frames(p, q), (q,), (qd,))
    skew = _linalg.einsum("lki,lkj->lij", rot, rot_dot)  # R^T Rdot = [w_body]x
    omega = jnp.stack([skew[:, 2, 1], skew[:, 0, 2], skew[:, 1, 0]], axis=-1)
    return rot, origins, origins_dot, omega
