"""One-leg functions evaluated for many legs at once, every array element a vector over the legs.

``leg_map(fn, *args)`` computes ``jax.vmap(fn)(*args)``, but not through vmap:
it traces fn for one leg, then evaluates that jaxpr with every element of every
array replaced by a vector over the legs ("structure of arrays"). What a leg's
arrays held becomes a flat program of elementwise operations on leg vectors:
no small matrix products, reductions, gathers or transposes remain, constants
(the nominal leg, the settings, the reference) are folded into the code, and
work that is multiplied by a known zero disappears (x * 0 is taken as 0, so a NaN
times a known zero is not propagated: the loop flags a leg from its state, which this
leaves alone). Loops in fn (``lax.scan``) stay loops.

With ``backend="pallas"`` that program runs as a short chain of Pallas kernels,
each one stretch of at most ``max_ops`` operations for a block of legs, held in
registers; only the values live across a cut go through memory, one array a
kernel and dtype. Triton's compile time grows faster than a kernel's length: on
an H100 with jax 0.11.2 the closed loop's control step compiled in 46 s as one
kernel, 6 s as five.
With ``backend="xla"`` the program is left to XLA's fusion.

Only fixed-trip loops, elementwise primitives, shape manipulation, and gathers
at constant indices are supported: enough for the closed loop's step (see
``_shape_ops.OPS``). Anything else raises NotImplementedError naming the primitive.

The package, in the order a call goes through it:
  _leg_map     leg_map and row_map: trace one leg, pack the legs' arrays into rows, run, unpack
  _interpreter the jaxpr evaluated on object arrays of leg vectors (the flat program)
  _partition   where that program is cut into kernels
  _pallas      the chain of Pallas kernels
  _loop        rollout_legs: the closed loop, each control step one row_map call on rows it carries
  _compat      the only module touching JAX internals (jaxpr classes, loop and call
               parameters), with TESTED_JAX, the releases it was checked on
Outside TESTED_JAX, ``fallback_reason`` tells a caller (the Monte Carlo) why the kernels
cannot run here, so that it can run the vmapped loop instead of failing.
"""

from __future__ import annotations

from typing import Callable

from jaxleg._kernel import _compat
from jaxleg._kernel._compat import TESTED_JAX, jax_tested
from jaxleg._kernel._leg_map import BACKENDS, KERNEL_BUDGET, KERNEL_OPS, OverBudget, leg_map
from jaxleg._kernel._loop import rollout_legs

__all__ = ["BACKENDS", "KERNEL_BUDGET", "KERNEL_OPS", "OverBudget", "TESTED_JAX", "fallback_reason", "jax_tested",
           "leg_map", "rollout_legs"]


def fallback_reason(trace: Callable[[], object]) -> str | None:
    """Why the kernels cannot run on this JAX, or None: they can, or JAX is a tested release.

    On a JAX release outside ``TESTED_JAX``, calls ``trace()`` (which should trace the
    kernels' program, e.g. under ``jax.eval_shape``) and returns the error it raised,
    as one line. On a tested release it calls nothing: a failure there is a bug, and
    it raises where the kernels are built. A ValueError (the caller's input refused) is
    raised, not returned.
    """
    if jax_tested():
        return None
    import jax
    try:
        trace()
    except ValueError:
        raise
    except Exception as error:  # whatever an untested JAX breaks: the primitive, a parameter, a class
        return (f"jax {jax.__version__} is outside the releases leg_map was tested on "
                f"({_compat.TESTED_JAX[0]} to {_compat.TESTED_JAX[1]}), and tracing the kernels failed there: "
                f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}")
    return None
