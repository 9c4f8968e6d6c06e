"""What a run on any robot is built from: its plant's inertials scaled physically, and a default excitation."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxleg._robot import Robot


def scaled_inertials(pi, mass=1.0, com=1.0, inertia=1.0):
    """pi (..., nbody, 10) with each body's mass times ``mass``, its centre of mass (from the frame's origin) times
    ``com`` and its rotational inertia about the centre of mass times ``inertia``: a physical body stays one. The
    factors are numbers or arrays broadcasting to (..., nbody)."""
    m, first = pi[..., 0], pi[..., 1:4]
    c = first / m[..., None]
    eye = jnp.eye(3, dtype=pi.dtype)
    shift = lambda mass_, c_: mass_[..., None, None] * (jnp.sum(c_ * c_, -1)[..., None, None] * eye
                                                         - c_[..., :, None] * c_[..., None, :])
    xx, xy, yy, xz, yz, zz = (pi[..., k] for k in range(4, 10))
    i_o = jnp.stack([jnp.stack([xx, xy, xz], -1), jnp.stack([xy, yy, yz], -1), jnp.stack([xz, yz, zz], -1)], -2)
    m_new, c_new = m * mass, c * jnp.asarray(com, pi.dtype)[..., None]
    i_new = (i_o - shift(m, c)) * jnp.asarray(inertia, pi.dtype)[..., None, None] + shift(m_new, c_new)
    entries = [i_new[..., i, j] for i, j in ((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2))]
    return jnp.concatenate([m_new[..., None], m_new[..., None] * c_new, jnp.stack(entries, -1)], -1)


def default_excitation(robot: Robot, base_frequency: float = 0.5, harmonics: int = 3, fraction: float = 0.5,
                       amplitude: float = 0.5, dtype=None):
    """A persistently exciting ``MultiSine`` for any robot: each joint about the middle of its range, a different
    mix of H harmonics of base_frequency Hz (default_multisine's fixed pattern), its amplitudes summing to
    fraction of the half range, at most ``amplitude`` rad for a hinge (a fifth of it in m for a slide), so every
    joint stays within its limits (an unlimited hinge's range taken as +-pi rad, a slide's as +-1 m)."""
    from jaxleg._trajectories import MultiSine
    if harmonics < 1 or not 0.0 < fraction <= 1.0 or not base_frequency > 0.0 or not amplitude > 0.0:
        raise ValueError(f"harmonics = {harmonics}, fraction = {fraction}, base_frequency = {base_frequency}, "
                         f"amplitude = {amplitude}; expected harmonics >= 1, 0 < fraction <= 1, base_frequency > 0 Hz "
                         "and amplitude > 0 rad")
    wide = np.array([np.pi if kind == "hinge" else 1.0 for kind in robot.joint_types])
    ranges = np.array(robot.joint_ranges, float).reshape(robot.nv, 2)
    lower = np.where(np.isfinite(ranges[:, 0]), ranges[:, 0], -wide)
    upper = np.where(np.isfinite(ranges[:, 1]), ranges[:, 1], wide)
    h, j = np.arange(1, harmonics + 1), np.arange(robot.nv)[:, None]
    sin_coef, cos_coef = np.cos(1.3 * j + 0.7 * h) / h, np.sin(0.9 * j + 1.1 * h) / h
    cap = np.where(np.array(robot.joint_types) == "hinge", amplitude, 0.2 * amplitude)
    reach = np.minimum(fraction * 0.5 * (upper - lower), cap)
    scale = reach[:, None] / np.sum(np.hypot(sin_coef, cos_coef), axis=1, keepdims=True)
    as_array = lambda x: jnp.asarray(x, dtype)
    return MultiSine(as_array(0.5 * (lower + upper)), as_array(sin_coef * scale), as_array(cos_coef * scale),
                     as_array(base_frequency), as_array(lower), as_array(upper))
