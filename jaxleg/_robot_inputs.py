"""What a run on any robot is built from: its plant's inertials scaled physically, and a default excitation."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxleg._robot import Robot
from jaxleg._tree import finite_ranges, scaled_body


def scaled_inertials(pi, mass=1.0, com=1.0, inertia=1.0):
    """pi (..., nbody, 10) with each body's mass times ``mass``, its centre of mass (from the frame's origin) times
    ``com`` and its rotational inertia about the centre of mass times ``inertia``: a physical body stays one. The
    factors are numbers or arrays broadcasting to (..., nbody)."""
    as_factor = lambda x: jnp.asarray(x, pi.dtype)
    return jnp.vectorize(scaled_body, signature="(10),(),(),()->(10)")(pi, as_factor(mass), as_factor(com),
                                                                       as_factor(inertia))


def default_excitation(robot: Robot, base_frequency: float = 0.5, harmonics: int = 3, fraction: float = 0.5,
                       amplitude: float = 0.5, dtype=None):
    """A persistently exciting ``MultiSine`` for any robot: each joint about the middle of its range, a different
    mix of H harmonics of base_frequency Hz (default_multisine's fixed pattern), its amplitudes summing to
    fraction of the half range, at most ``amplitude`` rad for a hinge (a fifth of it in m for a slide), so every
    joint stays within its limits (an unlimited hinge's range taken as +-pi rad, a slide's as +-1 m)."""
    from jaxleg._trajectories import MultiSine, multisine_pattern
    if harmonics < 1 or not 0.0 < fraction <= 1.0 or not base_frequency > 0.0 or not amplitude > 0.0:
        raise ValueError(f"harmonics = {harmonics}, fraction = {fraction}, base_frequency = {base_frequency}, "
                         f"amplitude = {amplitude}; expected harmonics >= 1, 0 < fraction <= 1, base_frequency > 0 Hz "
                         "and amplitude > 0 rad")
    lower, upper = finite_ranges(robot)
    sin_coef, cos_coef, norm = multisine_pattern(robot.nv, harmonics)
    cap = np.where(np.array(robot.joint_types) == "hinge", amplitude, 0.2 * amplitude)
    scale = np.minimum(fraction * 0.5 * (upper - lower), cap)[:, None] / norm
    as_array = lambda x: jnp.asarray(x, dtype)
    return MultiSine(as_array(0.5 * (lower + upper)), as_array(sin_coef * scale), as_array(cos_coef * scale),
                     as_array(base_frequency), as_array(lower), as_array(upper))
