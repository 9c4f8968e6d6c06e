"""The checks ``LoopSettings`` makes of concrete values where it is built or replaced (traced ones pass)."""

from __future__ import annotations

import jax
import numpy as np

from jaxleg._dims import LEG
from jaxleg._errors import ConfigError

JOINTS = ("joints",)  # the trailing shape of a per-joint setting: the gains' joint count (the leg's 4, a robot's nv)

# field -> (trailing shape, lowest value, lowest excluded, infinity allowed, highest value, unit)
_RULES = {
    "gains.kp": (JOINTS, 0.0, False, False, np.inf, "1/s^2"),
    "gains.kd": (JOINTS, 0.0, False, False, np.inf, "1/s"),
    "gains.torque_limit": (JOINTS, 0.0, True, True, np.inf, "N m (inf: none)"),
    "estimator.forgetting": ((), 0.0, True, False, 1.0, ""),
    "estimator.noise_weight": ((), 0.0, True, False, np.inf, ""),
    "estimator.p0": ((), 0.0, False, False, np.inf, "(0: the estimate never moves)"),
    "estimator.max_trace": ((), 0.0, True, True, np.inf, "(inf: no cap)"),
    "sensor.q_noise": ((), 0.0, False, False, np.inf, "rad"),
    "sensor.qd_noise": ((), 0.0, False, False, np.inf, "rad/s"),
    "sensor.filter_bandwidth": ((), 0.0, True, False, np.inf, "rad/s"),
    "scenario.payload_mass": ((), 0.0, False, False, np.inf, "kg"),
    "scenario.payload_time": ((), 0.0, False, True, np.inf, "s (inf: never)"),
    "effects.damping": (JOINTS, 0.0, False, False, np.inf, "N m s/rad"),
    "effects.friction": (JOINTS, 0.0, False, False, np.inf, "N m"),
    "effects.friction_velocity": ((), 0.0, True, False, np.inf, "rad/s"),
    "effects.armature": (JOINTS, 0.0, False, False, np.inf, "kg m^2"),
    "effects.sensor_bias": (JOINTS, -np.inf, False, False, np.inf, "N m"),
    "speed_limit": ((), 0.0, True, True, np.inf, "rad/s (inf: no divergence by speed)"),
}


def _expected(lowest, excluded, infinite, highest, unit) -> str:
    low = "" if lowest == -np.inf else (f"> {lowest:g}" if excluded else f">= {lowest:g}")
    high = "" if highest == np.inf else f"<= {highest:g}"
    bound = " and ".join(b for b in (low, high) if b) or "any"
    return f"{'' if infinite else 'finite '}values {bound}{', in ' + unit if unit else ''}"


def check_settings(settings):
    """settings, or ConfigError naming the first field (``LoopSettings.gains.kp``, ...) whose concrete value is
    not a float32 or float64 array of its shape (leading batch axes allowed) within its range."""
    leaves = jax.tree_util.tree_leaves_with_path(settings)
    if any(isinstance(x, jax.core.Tracer) for _, x in leaves):
        return settings
    dtypes, joints = set(), np.shape(settings.gains.kp)[-1:] or (LEG.joints,)
    for path, leaf in leaves:
        name = jax.tree_util.keystr(path, simple=True, separator=".")
        field = f"LoopSettings.{name}"
        value = np.asarray(leaf)
        if value.dtype not in (np.float32, np.float64):
            raise ConfigError(field, f"an array of dtype {value.dtype}; expected float32 or float64")
        dtypes.add(value.dtype)
        if len(dtypes) > 1:
            raise ConfigError(field, f"of dtype {value.dtype}, beside {min(dtypes - {value.dtype})}; expected every "
                              "setting in one dtype (build them with LoopSettings.default(dtype, ...))")
        shape, lowest, excluded, infinite, highest, unit = _RULES[name]
        shape = joints if shape == JOINTS else shape
        if value.shape[value.ndim - len(shape):] != shape or value.ndim < len(shape):
            raise ConfigError(field, f"of shape {value.shape}; expected {shape} (with any leading batch axes)")
        bad = np.isnan(value) | (value < lowest) | (value > highest)
        bad |= (value <= lowest) if excluded else False
        bad |= np.isinf(value) & (not infinite)
        if np.any(bad):
            first = value[bad].flat[0]
            raise ConfigError(field, f"{float(first)!r}; expected {_expected(lowest, excluded, infinite, highest, unit)}")
    return settings
