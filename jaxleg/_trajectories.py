"""Reference trajectories: pytrees that map a time t (s) to (q_ref, qd_ref, qdd_ref).

Each is a NamedTuple of arrays, so it can be vmapped, and its coefficients can be
differentiated through; call it on a time to evaluate it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg._dims import LEG


class Reference(NamedTuple):
    """A joint-space reference at one instant."""

    q: jax.Array  # (4,) rad
    qd: jax.Array  # (4,) rad/s
    qdd: jax.Array  # (4,) rad/s^2


# Default joint limits, rad: hip_z, hip_y (kept well inside the gimbal lock at
# +-pi/2), hip_x, knee.
DEFAULT_LOWER = (-1.0, -0.9, -0.8, 0.1)
DEFAULT_UPPER = (1.0, 0.9, 0.8, 1.8)


class Quintic(NamedTuple):
    """Rest-to-rest quintic interpolation through waypoints (the paper's reference).

    Between consecutive waypoints the motion is q_i + (q_{i+1} - q_i) s(u),
    s(u) = 10 u^3 - 15 u^4 + 6 u^5, u = (t - t_i) / (t_{i+1} - t_i): zero velocity
    and acceleration at every waypoint. Before times[0] and after times[-1] the
    reference holds the end waypoints.
    """

    waypoints: jax.Array  # (n, 4) rad
    times: jax.Array  # (n,) s, increasing

    def __call__(self, t) -> Reference:
        times = self.times
        i = jnp.clip(jnp.searchsorted(times, t, side="right") - 1, 0, times.shape[0] - 2)
        span = times[i + 1] - times[i]
        u = jnp.clip((t - times[i]) / span, 0.0, 1.0)
        inside = (t >= times[0]) & (t <= times[-1])
        s = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
        ds = 30.0 * u**2 * (1.0 - u) ** 2 / span
        dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / span**2
        delta = self.waypoints[i + 1] - self.waypoints[i]
        zero = jnp.zeros_like(delta)
        return Reference(self.waypoints[i] + delta * s,
                         jnp.where(inside, delta * ds, zero), jnp.where(inside, delta * dds, zero))


class MultiSine(NamedTuple):
    """A persistently exciting multi-sine (Fourier) trajectory inside joint limits.

    q_j(t) = c_j + k_j sum_h (a_jh sin(w_h t) + b_jh cos(w_h t)), w_h = 2 pi h f0,
    h = 1..H. The factor k_j = min(1, margin_j / sum_h |(a_jh, b_jh)|), margin_j
    being c_j's distance to the nearer limit, keeps every joint inside its
    limits whatever the coefficients (and stays differentiable in them).
    """

    center: jax.Array  # (4,) rad
    sin_coef: jax.Array  # (4, H) rad
    cos_coef: jax.Array  # (4, H) rad
    base_frequency: jax.Array  # () Hz
    lower: jax.Array  # (4,) rad
    upper: jax.Array  # (4,) rad

    def scale(self) -> jax.Array:
        """k_j (4,): how much each joint's amplitudes are shrunk to respect the limits."""
        bound = jnp.sum(jnp.sqrt(self.sin_coef**2 + self.cos_coef**2 + 1e-30), axis=1)
        margin = jnp.minimum(self.upper - self.center, self.center - self.lower)
        return jnp.minimum(1.0, margin / bound)

    def __call__(self, t) -> Reference:
        h = jnp.arange(1, self.sin_coef.shape[1] + 1, dtype=self.sin_coef.dtype)
        w = 2.0 * jnp.pi * self.base_frequency * h
        s, c = jnp.sin(w * t), jnp.cos(w * t)
        k = self.scale()[:, None]
        a, b = self.sin_coef * k, self.cos_coef * k
        q = self.center + jnp.sum(a * s + b * c, axis=1)  # sums of products: no TF32 on GPUs
        qd = jnp.sum(w * (a * c - b * s), axis=1)
        qdd = -jnp.sum(w**2 * (a * s + b * c), axis=1)
        return Reference(q, qd, qdd)


def _limits(lower, upper):
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    if lower.shape != (LEG.joints,) or upper.shape != (LEG.joints,) or not np.all(lower < upper):
        raise ValueError(f"joint limits lower={lower.tolist()}, upper={upper.tolist()}; expected two ({LEG.joints},) "
                         "arrays with lower < upper (rad)")
    if np.any(np.abs(np.concatenate([lower[1:2], upper[1:2]])) >= np.pi / 2):
        raise ValueError(f"hip_y limits {lower[1]}, {upper[1]} reach the gimbal lock at +-pi/2; expected "
                         "|q_y_hip| < pi/2")
    return lower, upper


def quintic(waypoints, times, dtype=None) -> Quintic:
    """A Quintic through waypoints (n, 4) rad at times (n,) s, n >= 2, times increasing."""
    waypoints, times = np.asarray(waypoints, float), np.asarray(times, float)
    if waypoints.ndim != 2 or waypoints.shape[1] != 4 or waypoints.shape[0] < 2:
        raise ValueError(f"waypoints has shape {waypoints.shape}; expected (n, 4) with n >= 2")
    if times.shape != (waypoints.shape[0],) or not np.all(np.diff(times) > 0):
        raise ValueError(f"times = {times.tolist()}; expected {waypoints.shape[0]} increasing values (s)")
    if not (np.all(np.isfinite(waypoints)) and np.all(np.isfinite(times))):
        raise ValueError(f"waypoints = {waypoints.tolist()}, times = {times.tolist()}; expected finite values")
    locked = np.abs(waypoints[:, 1]) >= np.pi / 2
    if np.any(locked):
        i = int(np.argmax(locked))
        raise ValueError(f"waypoints[{i}] has q_y_hip = {float(waypoints[i, 1])!r} rad, at or past the gimbal lock at "
                         "+-pi/2; expected |q_y_hip| < pi/2 (a quintic between waypoints stays between them)")
    return Quintic(jnp.asarray(waypoints, dtype), jnp.asarray(times, dtype))


def default_quintic(duration: float = 10.0, dtype=None) -> Quintic:
    """The paper's reference motion: from one joint state to another and back, rest to rest."""
    start = np.array([0.0, 0.0, 0.0, 0.6])
    end = np.array([0.6, 0.5, -0.4, 1.4])
    return quintic(np.stack([start, end, start]), np.array([0.0, 0.5, 1.0]) * duration, dtype)


def multisine(center, sin_coef, cos_coef, base_frequency, lower=DEFAULT_LOWER, upper=DEFAULT_UPPER,
              dtype=None) -> MultiSine:
    """A MultiSine after checking its arguments (rad, Hz)."""
    lower, upper = _limits(lower, upper)
    center = np.asarray(center, float)
    sin_coef, cos_coef = np.asarray(sin_coef, float), np.asarray(cos_coef, float)
    if center.shape != (LEG.joints,) or not np.all((center > lower) & (center < upper)):
        raise ValueError(f"center = {center.tolist()}; expected ({LEG.joints},) strictly inside the joint limits")
    if sin_coef.ndim != 2 or sin_coef.shape[0] != LEG.joints or cos_coef.shape != sin_coef.shape:
        raise ValueError(f"sin_coef/cos_coef have shapes {sin_coef.shape}/{cos_coef.shape}; expected equal (4, H)")
    if not (np.isfinite(base_frequency) and base_frequency > 0):
        raise ValueError(f"base_frequency = {base_frequency!r}; expected a finite value > 0 Hz")
    for name, value in (("sin_coef", sin_coef), ("cos_coef", cos_coef)):
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{name} = {value.tolist()}; expected finite amplitudes (rad)")
    as_array = lambda x: jnp.asarray(x, dtype)
    return MultiSine(as_array(center), as_array(sin_coef), as_array(cos_coef), as_array(base_frequency),
                     as_array(lower), as_array(upper))


def multisine_pattern(joints: int, harmonics: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fixed coefficient pattern (sin, cos), each (joints, H), and each joint's amplitude sum (joints, 1):
    each joint a different mix of the H harmonics (no randomness)."""
    if harmonics < 1:
        raise ValueError(f"harmonics = {harmonics}; expected >= 1")
    h, j = np.arange(1, harmonics + 1), np.arange(joints)[:, None]
    sin_coef, cos_coef = np.cos(1.3 * j + 0.7 * h) / h, np.sin(0.9 * j + 1.1 * h) / h
    return sin_coef, cos_coef, np.sum(np.hypot(sin_coef, cos_coef), axis=1, keepdims=True)


def default_multisine(base_frequency: float = 0.5, harmonics: int = 3, amplitude: float = 0.5,
                      dtype=None) -> MultiSine:
    """A fixed persistently exciting multi-sine: each joint a different mix of H harmonics.

    The coefficients follow a fixed pattern (no randomness), each joint's
    amplitudes summing to about ``amplitude`` rad before the limit scaling.
    """
    sin_coef, cos_coef, norm = multisine_pattern(LEG.joints, harmonics)
    center = np.array([0.0, 0.0, 0.0, 0.95])
    return multisine(center, amplitude * sin_coef / norm, amplitude * cos_coef / norm, base_frequency,
                     dtype=dtype)


def check_reference(reference, robot_joints: int | None = None) -> None:
    """Where a run starts: a concrete ``Quintic`` or ``MultiSine`` as its builder would have checked it
    (ValueError naming the field); any other reference pytree passes as it is. For a robot of robot_joints joints
    (not the leg): a ``MultiSine`` of that many joints, finite, its centre strictly within its limits."""
    builders = {Quintic: lambda r: quintic(r.waypoints, r.times),
                MultiSine: lambda r: multisine(r.center, r.sin_coef, r.cos_coef, float(r.base_frequency), r.lower,
                                               r.upper)}
    if type(reference) not in builders:
        return
    leaves = jax.tree.leaves(reference)
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
        return
    if type(reference) is MultiSine and np.asarray(reference.base_frequency).shape != ():
        raise ValueError(f"MultiSine.base_frequency has shape {np.asarray(reference.base_frequency).shape}; "
                         "expected () (one reference per run)")
    if robot_joints is None:
        builders[type(reference)](reference)
        return
    center, lower, upper = (np.asarray(x) for x in (reference.center, reference.lower, reference.upper))
    finite = all(np.all(np.isfinite(np.asarray(x))) for x in leaves)
    shapes = center.shape == (robot_joints,) and np.shape(reference.sin_coef)[0] == robot_joints
    if type(reference) is not MultiSine or not shapes or not finite or not np.all((lower < center) & (center < upper)):
        raise ValueError(f"reference: a {type(reference).__name__} of center {center.tolist()}; expected a MultiSine "
                         f"of {robot_joints} joints, finite, its center strictly within its limits (see "
                         "jaxleg.robot.default_excitation)")
