"""jaxleg.compiler_options: accepted where XLA knows them, harmless to the numbers, never nested."""

import jax
import jax.numpy as jnp
import numpy as np

import jaxleg
from jaxleg import _xla

P_NOM = jaxleg.LegParams.default()
P_TRUE = P_NOM.replace(com=P_NOM.com.at[:, 2].multiply(1.2))
REF = jaxleg.default_multisine()
CONFIG = jaxleg.LoopConfig(n_steps=30)


def test_the_options_change_the_code_not_the_numbers():
    settings = jaxleg.LoopSettings.default(p0=1e6)
    lowered = jaxleg.rollout.lower(CONFIG, P_TRUE, P_NOM, REF, settings, jax.random.key(0))
    options = jaxleg.compiler_options()
    if jax.__version_info__ < (0, 11):  # the emitters' switch exists on jax 0.10's XLA
        assert options == {"xla_cpu_use_fusion_emitters": False}
    other = {"xla_cpu_use_fusion_emitters": True} if options else None  # the suite's default is the options'
    tuned, default = (lowered.compile(o)(P_TRUE, P_NOM, REF, settings, jax.random.key(0)) for o in (options, other))
    for field in ("q", "theta_hat", "rel_error"):
        np.testing.assert_allclose(getattr(tuned, field), getattr(default, field), rtol=1e-9, atol=1e-12)


def test_an_option_this_xla_does_not_know_is_left_out(monkeypatch):
    monkeypatch.setattr(_xla, "_CPU_OPTIONS", {"xla_cpu_no_such_option_anywhere": True})
    _xla._accepted.cache_clear()
    try:
        assert jaxleg.compiler_options("cpu") == {}
    finally:
        _xla._accepted.cache_clear()
    assert jaxleg.compiler_options("gpu") == {}


def test_a_program_jitted_with_the_options_still_composes():
    program = _xla.jit(lambda x: jnp.sin(x) * 2.0)
    x = jnp.linspace(0.0, 1.0, 5)
    expected = np.sin(np.linspace(0.0, 1.0, 5)) * 2.0
    np.testing.assert_allclose(program(x), expected, rtol=1e-12)
    np.testing.assert_allclose(jax.jit(lambda y: program(y) + 1.0)(x), expected + 1.0, rtol=1e-12)
    assert jax.eval_shape(program, x).shape == (5,)
