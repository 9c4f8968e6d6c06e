"""The 20 inertial parameters: per link, about the link frame's origin, in the link frame.

Order per link (upper then lower), as Pinocchio's ``toDynamicParameters``:
``m, m cx, m cy, m cz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz`` in kg, kg m, kg m^2.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxleg._dims import INERTIAL_FIELDS, LEG
from jaxleg._params import LegParams, replace_unchecked
from jaxleg._robot import RobotParams
from jaxleg._types import Inertial

N_INERTIAL = LEG.inertial
INERTIAL_NAMES = tuple(
    f"{link}.{name}"
    for link in LEG.body_names
    for name in INERTIAL_FIELDS)
_TRIU = ((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2))


def parallel_axis(mass, offset):
    """m (|d|^2 1 - d d^T), (3, 3) kg m^2: what a point mass m at offset d (3,) m adds to an inertia tensor."""
    return mass * (jnp.sum(offset**2) * jnp.eye(3, dtype=offset.dtype) - jnp.outer(offset, offset))


def link_inertial(mass, com, inertia):
    """(10,) parameters of one link about its frame's origin."""
    i_origin = inertia + parallel_axis(mass, com)
    second = jnp.stack([i_origin[i, j] for i, j in _TRIU])
    return jnp.concatenate([mass[None], mass * com, second])


def inertial_parameters(p: LegParams) -> Inertial:
    """The 20 inertial parameters of a leg, (20,) in kg, kg m, kg m^2; of a ``RobotParams``, its (..., 10 nbody)."""
    if isinstance(p, RobotParams):
        return p.pi.reshape(*p.pi.shape[:-2], -1)
    return jnp.concatenate([link_inertial(p.mass[i], p.com[i], p.inertia[i]) for i in range(LEG.bodies)])


def unpack_link(pi: jax.Array):
    """One link's (10,) parameters -> mass (), first moment m c (3,), inertia about the origin (3, 3)."""
    mass, first = pi[0], pi[1:4]
    entries = dict(zip(_TRIU, pi[4:]))  # assembled entry by entry: no scatter (the Pallas kernels have none)
    i_origin = jnp.stack([jnp.stack([entries[min(i, j), max(i, j)] for j in range(3)]) for i in range(3)])
    return mass, first, i_origin


def attach_payload(p: LegParams, mass) -> LegParams:
    """The leg with a point mass (kg) rigidly attached at the tip, merged into the lower link. A ``RobotParams``:
    the point mass at the last moving body's frame origin."""
    if isinstance(p, RobotParams):
        return RobotParams(p.robot, p.pi.at[..., -1, 0].add(mass))
    tip = jnp.zeros(3, p.com.dtype).at[2].set(p.lower_length)
    m2, c2, i2 = p.mass[1], p.com[1], p.inertia[1]
    total = m2 + mass
    com = (m2 * c2 + mass * tip) / total
    inertia = i2 + parallel_axis(m2, c2 - com) + parallel_axis(mass, tip - com)
    return replace_unchecked(p, mass=p.mass.at[1].set(total), com=p.com.at[1].set(com),
                             inertia=p.inertia.at[1].set(inertia))
