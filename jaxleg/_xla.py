"""The XLA compile options of jaxleg's top-level programs.

XLA's CPU backend emits its fusions through MLIR by default. One leg's
programs are hundreds of small fusions, and for them jax 0.10's older LLVM
emitters compile faster: on the project's 2-core CPU the single-leg 10 s
``rollout`` compiled in 3.2 s against 5.9 (2026-12-24). A batch of legs or arms
(the Monte Carlo's programs, which compile with XLA's defaults) runs as fast or
faster without them and compiles faster (``benchmarks/emitters.py``). Later XLA
releases drop the option (jax 0.11.2 rejects it), so it is asked for only where
the running XLA accepts it.
"""

import functools

import jax
import numpy as np

_CPU_OPTIONS = {"xla_cpu_use_fusion_emitters": False}


@functools.cache
def _accepted(backend: str) -> dict:
    if backend != "cpu":
        return {}
    try:  # one tiny compile per process tells whether this XLA knows the option
        x = jax.device_put(np.float32(0), jax.local_devices(backend="cpu")[0])
        jax.jit(lambda x: x).lower(x).compile(_CPU_OPTIONS)
    except Exception as error:  # XLA raises its own runtime error type, named differently across versions
        if "compile option" not in str(error):
            raise
        return {}
    return dict(_CPU_OPTIONS)


def compiler_options(backend: str | None = None) -> dict:
    """XLA options for the outermost jit of a program that runs jaxleg on ``backend`` (default JAX's).

    ``jax.jit(fn, compiler_options=jaxleg.compiler_options())`` or
    ``jaxleg.rollout.lower(...).compile(jaxleg.compiler_options())``. JAX accepts
    compile options only on a top-level jit, so jaxleg's composable functions
    (``rollout``, ``rollout_segment``) are plain jits, and its programs (Monte
    Carlo, tuning, identification, the CLI) pass these. Empty where no option helps.
    """
    return dict(_accepted(backend or jax.default_backend()))


def jit(fn=None, **kwargs):
    """``jax.jit`` with ``compiler_options()``, for top-level programs; a decorator with or without arguments.

    The options are looked up at the first call (or ``lower``), not at import. Called
    inside another trace (``jax.eval_shape``, an outer jit), it is a plain jit.
    """
    if fn is None:
        return functools.partial(jit, **kwargs)
    plain = jax.jit(fn, **kwargs)

    @functools.cache
    def with_options():
        return jax.jit(fn, compiler_options=compiler_options(), **kwargs)

    def pick(args, kw):
        traced = any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves((args, kw)))
        return plain if traced else with_options()

    @functools.wraps(fn)
    def call(*args, **kw):
        return pick(args, kw)(*args, **kw)
    call.lower = lambda *args, **kw: pick(args, kw).lower(*args, **kw)
    return call
