"""``leg_map``: a one-leg function evaluated for many legs at once, every array element a leg vector."""

from __future__ import annotations

import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg._kernel._interpreter import Evaluator, const_array
from jaxleg._kernel._pallas import pallas_program, storage

BACKENDS = ("pallas", "xla")
KERNEL_OPS = 1000  # leg_map's default max_ops


def _pack(leaves, legs):
    """Leaves (legs, ...) -> {storage dtype: (rows, legs)} and, per leaf, (storage dtype, first row, shape, dtype)."""
    groups, where = {}, []
    for x in leaves:
        key = storage(x.dtype)
        rows = x.reshape(legs, -1).astype(key).T
        start = sum(g.shape[0] for g in groups.get(key, []))
        groups.setdefault(key, []).append(rows)
        where.append((key, start, x.shape[1:], x.dtype))
    return {k: jnp.concatenate(v) for k, v in groups.items()}, where


def leg_map(fn: Callable, *args, backend: str = "pallas", block: int = 128, interpret: bool = False,
            compiler_params=None, max_ops: int = KERNEL_OPS):
    """``jax.vmap(fn)(*args)`` evaluated element by element over the legs (the leading axis of every leaf).

    Args:
      fn: a function of one leg's arrays (pytrees) returning a pytree of arrays.
      *args: pytrees whose leaves all have the same leading size L (the legs).
      backend: "pallas" (Pallas kernels; L must be a multiple of block) or
        "xla" (the same elementwise program left to XLA).
      block: legs per Pallas program instance.
      interpret: run the Pallas kernels in interpret mode (CPU tests).
      compiler_params: passed to ``pallas_call`` (e.g. Triton's num_warps).
      max_ops: most operations on leg vectors per Pallas kernel. A longer
        program runs as a chain of kernels that pass the values live across
        each cut through memory: Triton's compile time grows faster than the
        kernel's length, and the traffic is small next to the arithmetic.

    Returns the pytree fn returns, with the legs leading.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend = {backend!r}; expected one of {BACKENDS}")
    if isinstance(max_ops, bool) or not isinstance(max_ops, int) or max_ops < 1:
        raise ValueError(f"max_ops = {max_ops!r}; expected a positive integer")
    leaves, treedef = jax.tree.flatten(args)
    legs = leaves[0].shape[0]
    if any(x.shape[:1] != (legs,) for x in leaves):
        raise ValueError(f"args: every leaf must lead with the legs axis ({legs}); got "
                         f"{sorted({x.shape for x in leaves})}")
    one = [jax.ShapeDtypeStruct(x.shape[1:], x.dtype) for x in leaves]
    closed, out_shape = jax.make_jaxpr(lambda *flat: fn(*jax.tree.unflatten(treedef, flat)), return_shape=True)(*one)
    out_leaves, out_tree = jax.tree.flatten(out_shape)
    consts = [const_array(c) for c in closed.consts]

    def program(width, load):
        """Run the jaxpr on leg vectors of size width; load(key, row) reads an input row."""
        ev = Evaluator(width)
        ins = []
        for key, start, shape, dtype in where_in:
            arr = np.empty(shape, object)
            for n, idx in enumerate(np.ndindex(shape)):
                row = load(key, start + n)
                arr[idx] = row != 0 if dtype == np.bool_ else row
            ins.append(arr)
        outs = ev.run(closed.jaxpr, consts, ins)
        rows = {}
        for arr, aval in zip(outs, out_leaves):
            key = storage(aval.dtype)
            rows.setdefault(key, []).extend(ev.vector(x, aval.dtype).astype(key) for x in arr.flat)
        return rows

    packed, where_in = _pack(leaves, legs)
    out_keys = []
    for aval in out_leaves:
        if storage(aval.dtype) not in out_keys:
            out_keys.append(storage(aval.dtype))
    out_rows = {k: sum(math.prod(a.shape) for a in out_leaves if storage(a.dtype) == k) for k in out_keys}
    in_keys = list(packed)

    if backend == "xla":
        results = program(legs, lambda key, row: packed[key][row])
        result = {k: jnp.stack(results[k]) for k in out_keys}
    else:
        if legs % block:
            raise ValueError(f"legs = {legs}; expected a multiple of block = {block} for backend 'pallas'")
        # One 1-D operand per row: every load and store is a contiguous run of block legs.
        in_rows = [(k, r) for k in in_keys for r in range(packed[k].shape[0])]
        index = {kr: n for n, kr in enumerate(in_rows)}

        def rows_program(*rows):
            results = program(block, lambda key, row: rows[index[(key, row)]])
            return [value for key in out_keys for value in results[key]]

        flat = jax.make_jaxpr(rows_program)(*[jax.ShapeDtypeStruct((block,), k) for k, _ in in_rows])
        flat_out = pallas_program(flat, [packed[k][r] for k, r in in_rows], block, interpret, compiler_params,
                                   max_ops)
        result, at = {}, 0
        for k in out_keys:
            result[k] = jnp.stack(flat_out[at:at + out_rows[k]])
            at += out_rows[k]

    outs, at = [], {k: 0 for k in out_keys}
    for aval in out_leaves:
        key, size = storage(aval.dtype), math.prod(aval.shape)
        rows = result[key][at[key]:at[key] + size]
        at[key] += size
        outs.append(rows.T.reshape((legs,) + aval.shape).astype(aval.dtype))
    return jax.tree.unflatten(out_tree, outs)
