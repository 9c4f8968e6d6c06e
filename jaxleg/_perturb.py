"""Batches of physically valid legs scattered around a nominal one."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxleg._params import LegParams, replace_unchecked
from jaxleg._robot import RobotParams
from jaxleg._robot_inputs import scaled_inertials
from jaxleg._types import Key

DISTRIBUTIONS = ("uniform", "normal")
_MIN_FACTOR = 0.05  # a perturbed CoM distance, mass or inertia keeps at least 5% of its nominal value


def _factors(key, shape, spread, distribution, dtype):
    # drawn in float32 whatever the legs' dtype, so that a float32 and a float64 population are the same legs
    if distribution == "uniform":
        u = jax.random.uniform(key, shape, jnp.float32, -1.0, 1.0)
    else:
        u = jax.random.normal(key, shape, jnp.float32)
    return jnp.maximum(1.0 + spread * u.astype(dtype), _MIN_FACTOR)


def perturb(key: Key, p_nom: LegParams, n: int, *, com_spread=0.2, mass_spread=0.0,
            inertia_spread=0.0, distribution: str = "uniform") -> LegParams:
    """n legs (a LegParams with leading axis n) around the single leg p_nom.

    Each link's CoM distance along its axis (the paper's unknowns) is scaled by
    1 + com_spread u; masses by 1 + mass_spread u; each inertia tensor by
    1 + inertia_spread u as a whole (so it stays positive definite and obeys the
    triangle inequality). u is uniform on [-1, 1] or standard normal, drawn
    independently per leg and link (in float32, whatever p_nom's dtype: a float32 and
    a float64 population of the same key are the same legs); every factor is kept
    >= 0.05, so every leg is physical. Lengths and gravity are the nominal ones.

    A robot's ``RobotParams``: per body, its CoM (from its frame's origin) scaled by 1 + com_spread u, its mass by
    1 + mass_spread u and its rotational inertia about the CoM by 1 + inertia_spread u (``scaled_inertials``),
    so every body stays physical.
    """
    if p_nom.batch_shape:
        raise ValueError(f"p_nom must be a single leg; got batch shape {p_nom.batch_shape}")
    if distribution not in DISTRIBUTIONS:
        raise ValueError(f"distribution = {distribution!r}; expected one of {DISTRIBUTIONS}")
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"n = {n!r}; expected an integer >= 1")
    for name, value in (("com_spread", com_spread), ("mass_spread", mass_spread),
                        ("inertia_spread", inertia_spread)):
        if not isinstance(value, jax.core.Tracer) and not 0.0 <= float(value) < 10.0:
            raise ValueError(f"{name} = {value!r}; expected a fraction >= 0")
    dtype = p_nom.mass.dtype
    k_com, k_mass, k_inertia = jax.random.split(key, 3)
    shape = (n, p_nom.mass.shape[-1])  # legs, bodies
    com_f = _factors(k_com, shape, com_spread, distribution, dtype)
    mass_f = _factors(k_mass, shape, mass_spread, distribution, dtype)
    inertia_f = _factors(k_inertia, shape, inertia_spread, distribution, dtype)
    if isinstance(p_nom, RobotParams):
        pi = jnp.broadcast_to(p_nom.pi, (n,) + p_nom.pi.shape)
        return RobotParams(p_nom.robot, scaled_inertials(pi, mass_f, com_f, inertia_f))
    batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), p_nom)
    return replace_unchecked(
        batch,
        com=batch.com.at[:, :, 2].multiply(com_f),
        mass=batch.mass * mass_f,
        inertia=batch.inertia * inertia_f[:, :, None, None],
    )
