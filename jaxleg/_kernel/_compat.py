"""The one module of ``jaxleg._kernel`` that touches JAX internals: jaxpr classes, primitive layouts.

The interpreter reads jaxprs as ``jax.make_jaxpr`` builds them: equations, literals,
the parameters of loops and calls. Their names and layouts change between JAX
releases (a scan's operand groups did from 0.10 to 0.11), so every such access is
here, and ``TESTED_JAX`` says which releases it was checked on: on CPU in Pallas'
interpreter by the tests, on a GPU by one run of ``benchmarks/throughput.py``.
"""

from __future__ import annotations

import importlib.util
import sys
import types

import jax
from jax.extend import core as jax_core
from jax.extend.core import Literal

# The JAX releases leg_map was checked on, first and last (inclusive): the CPU tests (0.10.2, Pallas'
# interpreter) and a GPU run of benchmarks/throughput.py (0.11.2, H100, 2.57e9 leg plant steps/s).
TESTED_JAX = ("0.10.2", "0.11.2")
CALLS = ("jit", "pjit", "closed_call", "core_call", "remat", "checkpoint", "custom_jvp_call", "custom_vjp_call",
         "custom_vjp_call_jaxpr")

__all__ = ["CALLS", "Literal", "TESTED_JAX", "call_body", "closed_fun", "dead_code_removed", "is_ref", "jax_tested",
           "jaxprs_in", "remember_no_tt_module", "scan_layout"]
TT_MODULE = "jaxlib.mlir.dialects.tt"  # the first place MLIR's Python bindings look for the "tt" dialect's module


def _release(version: str) -> tuple[int, ...]:
    return tuple(int("".join(c for c in part if c.isdigit()) or 0) for part in version.split(".")[:3])


def jax_tested(version: str | None = None) -> bool:
    """Whether JAX ``version`` (default: the running one) lies in ``TESTED_JAX``."""
    v = _release(version or jax.__version__)
    return _release(TESTED_JAX[0]) <= v <= _release(TESTED_JAX[1])


def remember_no_tt_module() -> None:
    """Make MLIR's search for a Python module of Triton's "tt" dialect succeed, once, with an empty one.

    MLIR looks for a dialect's module each time a value of that dialect is made and
    remembers only a search that succeeded. jaxlib ships none for "tt", so every
    Triton value of the Pallas lowering searched sys.path for three modules that do
    not exist: rls-physical's control step (23 kernels) took 32 s to lower on a
    2-core CPU, and takes 8 s with this (``benchmarks/lowering_time.py``). The
    lowered program is the same. Does nothing where such a module exists.
    """
    if TT_MODULE not in sys.modules and importlib.util.find_spec(TT_MODULE) is None:
        sys.modules[TT_MODULE] = types.ModuleType(TT_MODULE, "empty: MLIR's search for a 'tt' dialect module")


def jaxprs_in(params) -> list:
    """The jaxprs inside an equation's parameters (a loop's body, a call's callee)."""
    return list(jax_core.jaxprs_in_params(params))


def is_ref(var) -> bool:
    """Whether a jaxpr variable is a Pallas kernel's ref (a state reference, not a value)."""
    return hasattr(var.aval, "inner_aval")


def call_body(params):
    """(jaxpr, consts) of a call primitive's callee, whichever parameter holds it."""
    closed = params.get("jaxpr", params.get("call_jaxpr", params.get("fun_jaxpr")))
    inner = closed.jaxpr if hasattr(closed, "jaxpr") else closed
    return inner, list(getattr(closed, "consts", []))


def dead_code_removed(jaxpr):
    """jaxpr without what its outputs do not need, its inputs all kept: JAX's own pass, which also drops
    a loop's operands that its body does not read (an unused element of a product or of a vector op
    too: nothing is cut around it)."""
    from jax._src.interpreters import partial_eval as pe
    return pe.dce_jaxpr(jaxpr, [True] * len(jaxpr.outvars), instantiate=True)[0]


def closed_fun(consts: dict, ins: list, outs: list, eqns: list):
    """The function of ins computing outs by eqns, consts (variable -> value) closed over."""
    info = jax_core.DebugInfo("leg_map", "kernel", None, None)
    return jax_core.jaxpr_as_fun(jax_core.ClosedJaxpr(
        jax_core.Jaxpr(list(consts), ins, outs, eqns, debug_info=info), list(consts.values())))


def scan_layout(params, ins, body) -> tuple[int, int]:
    """(constants, carries) among a scan's operands, which run constants, carries, xs.

    JAX versions name them differently: num_consts and num_carry (0.10), the operand groups
    ft_in = (consts, carry, xs) (0.11), or num_carry alone, where the xs are the trailing
    operands one dimension longer than the body's matching inputs.
    """
    if "num_consts" in params:
        return params["num_consts"], params["num_carry"]
    if "ft_in" in params:  # a FlatTree of the groups (consts, carry, xs); len(group) counts its operands
        groups = getattr(params["ft_in"], "elts", params["ft_in"])
        sizes = [0 if group is None else len(group) for group in groups]
        if len(sizes) == 3 and sum(sizes) == len(ins):
            return sizes[0], sizes[1]
    if "num_carry" not in params:
        raise NotImplementedError(f"leg_map: a scan with {len(ins)} operands and parameters "
                                  f"{ {k: v for k, v in params.items() if k != 'jaxpr'} }")
    n_carry, n_xs = params["num_carry"], 0
    for x, v in zip(reversed(ins), reversed(body.invars)):
        if x.ndim != v.aval.ndim + 1:
            break
        n_xs += 1
    return len(ins) - n_carry - n_xs, n_carry
