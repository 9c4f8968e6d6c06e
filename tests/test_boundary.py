"""User mistakes at the library's boundary: a ValueError naming the argument or field, never a raw JAX error."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxleg
from jaxleg import montecarlo

LEG = jaxleg.LegParams.default()
REF = jaxleg.default_multisine()
SETTINGS = jaxleg.LoopSettings.default()
LOOP = jaxleg.LoopConfig(n_steps=200)
CONFIG = montecarlo.MonteCarloConfig.make(LOOP, legs=4, spread=0.1, tol=0.05, chunk=4)


def _as(dtype, tree):
    return jax.tree.map(lambda x: np.asarray(x, dtype), tree)


def test_a_reference_s_bad_values_are_refused_where_it_is_built():
    for frequency in (np.inf, np.nan, 0.0):
        with pytest.raises(ValueError, match="base_frequency = .*expected a finite value > 0 Hz"):
            jaxleg.multisine(REF.center, REF.sin_coef, REF.cos_coef, frequency)
    with pytest.raises(ValueError, match="sin_coef = .*expected finite amplitudes"):
        jaxleg.multisine(REF.center, np.asarray(REF.sin_coef) * np.nan, REF.cos_coef, 0.5)


def test_a_quintic_built_through_the_gimbal_lock_is_refused_where_a_run_starts(tmp_path):
    locked = jaxleg.Quintic(jnp.array([[0, 0, 0, .6], [0, 1.7, 0, 1.], [0, 0, 0, .6]]), jnp.array([0., 1., 2.]))
    with pytest.raises(ValueError, match=r"waypoints\[1\] has q_y_hip = 1.7 rad, at or past the gimbal lock"):
        jaxleg.montecarlo.run_monte_carlo(CONFIG, LEG, locked, SETTINGS, tmp_path, progress=False)
    assert not list(tmp_path.iterdir())


def test_a_leg_in_float16_or_in_two_dtypes_is_refused():
    with pytest.raises(ValueError, match="LegParams.upper_length has dtype float16; expected float32 or float64"):
        jaxleg.LegParams(**{k: np.asarray(v, np.float16) for k, v in LEG._asdict().items()})
    mixed = {k: np.asarray(v, np.float64) for k, v in LEG._asdict().items()}
    with pytest.raises(ValueError, match="LegParams.upper_length has dtype float64, mass float32; expected one dtype"):
        jaxleg.LegParams(**{**mixed, "mass": np.asarray(mixed["mass"], np.float32)})


def test_a_leg_whose_products_overflow_is_refused():
    """float64 inertias of 1e300: finite, but theta's norm is not (the run's error was NaN from step 0)."""
    with pytest.raises(ValueError, match=r"LegParams.inertia.*not finite or beyond \+-1.34e\+154 "
                                         r"\(float64: its squares must be finite\)"):
        LEG.replace(inertia=np.asarray(LEG.inertia, np.float64) * 1e300)


def test_arguments_of_mixed_dtypes_are_refused_naming_the_argument(tmp_path):
    leg32, settings64 = _as(np.float32, LEG), jaxleg.LoopSettings.default(jnp.float64)
    ref32 = jaxleg.default_multisine(dtype=jnp.float32)
    with pytest.raises(ValueError, match="settings is float64; expected float32, p_nom's"):
        jaxleg.rollout(LOOP, leg32, leg32, ref32, settings64, jax.random.key(0))
    with pytest.raises(ValueError, match="reference is float64; expected float32"):
        jaxleg.rollout(LOOP, leg32, leg32, jaxleg.default_multisine(dtype=jnp.float64), settings64,
                       jax.random.key(0))
    with pytest.raises(ValueError, match="settings is float64; expected float32, p_nom's"):
        jaxleg.montecarlo.run_monte_carlo(CONFIG, leg32, ref32, settings64, tmp_path, progress=False)


def test_a_batch_where_one_is_expected_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"p_nom is a batch of legs \(mass of shape \(3, 2\)\)"):
        jaxleg.montecarlo.run_monte_carlo(CONFIG, jaxleg.perturb(jax.random.key(0), LEG, 3), REF, SETTINGS, tmp_path,
                               progress=False)
    batched = jaxleg.LoopSettings.default(forgetting=[1.0, 1.0])
    with pytest.raises(ValueError, match="settings are batched"):
        jaxleg.montecarlo.run_monte_carlo(CONFIG, LEG, REF, batched, tmp_path, progress=False)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("field, value", [("seed", 1.5), ("seed", -1), ("seed", True), ("spread", -0.1),
                                          ("spread", np.nan), ("mass_spread", np.inf), ("tol", np.inf),
                                          ("tol", np.nan), ("legs", True)])
def test_monte_carlo_fields_are_validated(field, value):
    fields = dict(legs=4, spread=0.1, tol=0.05, chunk=4)
    with pytest.raises(ValueError, match=rf"MonteCarloConfig.{field} = "):
        montecarlo.MonteCarloConfig.make(LOOP, **{**fields, field: value}).validate()


def test_tune_refuses_a_quintic():
    legs = jaxleg.perturb(jax.random.key(0), LEG, 2)
    with pytest.raises(ValueError, match="reference is a Quintic; expected a MultiSine"):
        jaxleg.tuning.tune(jaxleg.tuning.TuneConfig(LOOP), LEG, jaxleg.default_quintic(), SETTINGS, legs,
                    jax.random.split(jax.random.key(0), 2))
