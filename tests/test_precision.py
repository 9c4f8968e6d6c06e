"""No matrix product below full precision anywhere in the loop, the truth or the statistics.

On NVIDIA GPUs a float32 ``dot_general`` at default precision runs in TF32 (about
1e-3 relative). These tests walk the float32 jaxprs of every entry point and fail
on any floating-point ``dot_general`` whose precision is not ``HIGHEST``.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.extend import core as jex_core

import jaxleg
from jaxleg import montecarlo

F32 = jnp.float32
P_NOM = jax.tree.map(lambda x: x.astype(F32), jaxleg.LegParams.default())
REF = jaxleg.default_multisine(dtype=F32)
HIGHEST = jax.lax.Precision.HIGHEST


def _subjaxprs(eqn):
    for value in eqn.params.values():
        for sub in value if isinstance(value, (tuple, list)) else (value,):
            if isinstance(sub, jex_core.ClosedJaxpr):
                yield sub.jaxpr
            elif isinstance(sub, jex_core.Jaxpr):
                yield sub


def low_precision_products(jaxpr) -> list[str]:
    """Where (file:line) each floating-point dot_general below HIGHEST precision was traced, nested jaxprs too."""
    found = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general" and jnp.issubdtype(eqn.invars[0].aval.dtype, jnp.floating):
            precision = eqn.params["precision"]
            if not (isinstance(precision, tuple) and all(p == HIGHEST for p in precision)):
                frames = [line.strip() for line in str(eqn.source_info.traceback).splitlines()
                          if "jaxleg/" in line and "tests/" not in line]
                found.append(" <- ".join(frames[-3:]) or "?")
        for sub in _subjaxprs(eqn):
            found += low_precision_products(sub)
    return found


def test_the_walker_finds_a_default_precision_product():
    jaxpr = jax.make_jaxpr(lambda a: (a @ a) + jnp.matmul(a, a, precision=HIGHEST))(jnp.ones((3, 3), F32))
    assert len(low_precision_products(jaxpr.jaxpr)) == 1
    nested = jax.make_jaxpr(lambda a: jax.lax.scan(lambda c, _: (c @ c, None), a, None, length=2)[0])(
        jnp.ones((3, 3), F32))
    assert len(low_precision_products(nested.jaxpr)) == 1


# every controller, estimator, parametrisation and acceleration mode at least once
CONFIGS = [jaxleg.LoopConfig(params=params, controller=controller, estimator=estimator, accel=accel, n_steps=3)
           for params, controller, estimator, accel in [
               ("com", "ctc", "rls-sqrt", "true"), ("com", "ctc", "rls", "filtered"),
               ("inertial", "ctc", "rls-physical", "difference"), ("com", "pd-gravity", "gradient", "difference"),
               ("com", "ctc-paper", "rls", "true"), ("inertial", "slotine-li", "composite", "filtered"),
               ("com", "slotine-li", "slotine-li", "true")]]


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: f"{c.params}-{c.controller}-{c.estimator}-{c.accel}")
def test_rollout_in_float32_uses_full_precision_products(config):
    settings = jaxleg.LoopSettings.default(F32, q_noise=1e-4, qd_noise=1e-3, payload_mass=0.5, payload_time=0.01)
    jaxpr = jax.make_jaxpr(lambda p, s: jaxleg.rollout(config, p, P_NOM, REF, s, jax.random.key(0)))(P_NOM, settings)
    assert low_precision_products(jaxpr.jaxpr) == []


def test_initial_state_and_rollout_segment_in_float32_use_full_precision_products():
    config, key = CONFIGS[0], jax.random.key(0)
    settings = jaxleg.LoopSettings.default(F32, q_noise=1e-4, qd_noise=1e-3)
    jaxpr = jax.make_jaxpr(lambda p: jaxleg.initial_state(config, p, P_NOM, REF, settings, key))(P_NOM)
    assert low_precision_products(jaxpr.jaxpr) == []
    state = jaxleg.initial_state(config, P_NOM, P_NOM, REF, settings, key)
    jaxpr = jax.make_jaxpr(lambda p, st: jaxleg.rollout_segment(config, p, P_NOM, REF, settings, key, st, 0))(
        P_NOM, state)
    assert low_precision_products(jaxpr.jaxpr) == []


def test_quintic_reference_uses_full_precision_products():
    config = jaxleg.LoopConfig(n_steps=3)
    ref = jaxleg.default_quintic(1.0, dtype=F32)
    settings = jaxleg.LoopSettings.default(F32)
    jaxpr = jax.make_jaxpr(lambda p: jaxleg.rollout(config, p, P_NOM, ref, settings, jax.random.key(0)))(P_NOM)
    assert low_precision_products(jaxpr.jaxpr) == []


def test_rollout_legs_in_float32_uses_full_precision_products():
    config = jaxleg.LoopConfig(n_steps=2)
    settings = jaxleg.LoopSettings.default(F32)
    legs = jaxleg.perturb(jax.random.key(0), P_NOM, 4, com_spread=0.2)
    state = jax.vmap(lambda p: jaxleg.initial_state(config, p, P_NOM, REF, settings, jax.random.key(0)))(legs)
    jaxpr = jax.make_jaxpr(lambda p, st: jaxleg.kernels.rollout_legs(config, p, P_NOM, REF, settings, st, 0, block=4,
                                                            interpret=True))(legs, state)
    assert low_precision_products(jaxpr.jaxpr) == []


@pytest.mark.parametrize("kernel", ["xla", "pallas"])  # what "auto" resolves to
def test_monte_carlo_programs_and_statistics_in_float32_use_full_precision_products(kernel):
    config = montecarlo.MonteCarloConfig.make(jaxleg.LoopConfig(n_steps=20), legs=4, spread=0.2, tol=0.05, chunk=4,
                                                mass_spread=0.1, kernel=kernel, hold=10)
    settings = jaxleg.LoopSettings.default(F32)
    well = jaxleg.identification.well_determined(config.loop, P_NOM, REF, settings)
    shared = montecarlo._programs.shared_values(config.loop, P_NOM, REF, settings, montecarlo.criteria(config, well, F32))
    programs, _ = montecarlo._programs.make_programs(config, shared, None)
    setup = jax.make_jaxpr(jaxleg.make_setup, static_argnums=0)(config.loop, P_NOM)  # computed once, before the programs
    assert low_precision_products(setup.jaxpr) == []
    legs = jaxleg.perturb(jax.random.key(0), P_NOM, 4, com_spread=0.2)
    keys = jax.vmap(lambda n: jax.random.fold_in(jax.random.key(0), n))(jnp.arange(4))
    init = jax.make_jaxpr(programs.init)(shared, legs, keys)
    assert low_precision_products(init.jaxpr) == []
    state = programs.init(shared, legs, keys)
    segment = jax.make_jaxpr(programs.segment(20))(shared, jnp.asarray(0), legs, keys, state)
    assert low_precision_products(segment.jaxpr) == []


def _tf32(x):
    """x rounded to TF32 (10 mantissa bits, to nearest): what an NVIDIA tensor core reads of a float32."""
    bits = jax.lax.bitcast_convert_type(x.astype(F32), jnp.uint32)
    return jax.lax.bitcast_convert_type((bits + jnp.uint32(0x1000)) & jnp.uint32(0xFFFFE000), F32)


def test_tf32_rounding_would_spoil_the_truth_and_full_float32_does_not():
    # why the products above must be HIGHEST: the 5-parameter truth of 4 096 legs whose masses and inertias
    # are off too, in float32 at full precision and with every product's operands rounded to TF32, against float64
    from jaxleg import _controllers, _inertia
    p64 = jaxleg.LegParams.default()
    legs64 = jaxleg.perturb(jax.random.key(0), p64, 4096, com_spread=0.2, mass_spread=0.1, inertia_spread=0.2)
    as32 = lambda tree: jax.tree.map(lambda x: x.astype(F32), tree)

    def truths(p, legs, matmul):
        model = _controllers.make_model("com", p)
        truth = jaxleg.make_truth(model)
        ym = matmul(truth.stacked, model.basis)
        u, s, vt = jnp.linalg.svd(ym, full_matrices=False)
        keep = s > max(ym.shape) * jnp.finfo(ym.dtype).eps * s[0] * 10.0
        pinv = matmul(vt.T * jnp.where(keep, 1.0 / jnp.where(keep, s, 1.0), 0.0), u.T)
        return np.asarray(jax.vmap(lambda leg: matmul(pinv, matmul(truth.stacked, _inertia.inertial_parameters(leg))))(
            legs), np.float64)
    exact = lambda a, b: jnp.matmul(a, b, precision=HIGHEST)
    reference = truths(p64, legs64, exact)
    error = lambda theta: np.median(np.linalg.norm(theta - reference, axis=1) / np.linalg.norm(reference, axis=1))
    full = error(truths(as32(p64), as32(legs64), exact))
    tf32 = error(truths(as32(p64), as32(legs64), lambda a, b: jnp.matmul(_tf32(a), _tf32(b), precision=HIGHEST)))
    assert full < 2e-5 and tf32 > 5e-3, (full, tf32)
