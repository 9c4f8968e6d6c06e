"""``leg_map``: a one-leg function evaluated for many legs at once, every array element a leg vector."""

from __future__ import annotations

import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg._kernel._interpreter import Evaluator, const_array
from jaxleg._kernel._pallas import pallas_program, storage
from jaxleg._scalar import kernel_trace

BACKENDS = ("pallas", "xla")
KERNEL_OPS = 1000  # leg_map's default max_ops
# The longest program the kernels are asked to compile: the largest measured, the leg's rls-physical control
# step (19 856 operations on leg vectors), took Triton 33 s on an H100 (jax 0.11.2, 2026-12-22); compile time
# grows with the length, so a robot's step of several times that runs vmapped instead.
KERNEL_BUDGET = 20_000


class OverBudget(Exception):
    """A program longer than ``row_map``'s budget; its message says how long, in one line."""


def rows_of(tree) -> list:
    """A pytree's leaves (legs, ...) as (legs,) rows in their storage dtype: leaf by leaf, each in C order."""
    rows = []
    for x in jax.tree.leaves(tree):
        rows.extend(x.reshape(x.shape[0], -1).astype(storage(x.dtype)).T)
    return rows


def tree_of(rows: list, shapes, batch: tuple):
    """rows_of's inverse: rows of shape batch (legs, or steps x legs) and shapes, a pytree of one leg's
    ShapeDtypeStructs, give that pytree with leaves batch + shape."""
    leaves, treedef = jax.tree.flatten(shapes)
    out, at = [], 0
    for aval in leaves:
        size = math.prod(aval.shape)
        part = jnp.stack(rows[at:at + size], axis=-1) if size else jnp.zeros(batch + (0,), aval.dtype)
        out.append(part.reshape(batch + aval.shape).astype(aval.dtype))
        at += size
    return jax.tree.unflatten(treedef, out)


def one_leg(tree):
    """The ShapeDtypeStructs of one leg of a pytree whose leaves lead with the legs axis."""
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), tree)


def row_map(fn: Callable, *shapes, backend: str = "pallas", block: int = 128, interpret: bool = False,
            compiler_params=None, max_ops: int = KERNEL_OPS,
            in_place: dict | None = None, budget: int | None = None) -> tuple[Callable, object]:
    """``leg_map`` on rows: (run, out_shapes), run(rows) taking and returning ``rows_of``'s (legs,) rows.

    shapes are one leg's arguments as pytrees of ShapeDtypeStructs; out_shapes is one
    leg's result, as ``tree_of`` wants it. A loop over legs' state (``rollout_legs``)
    carries the rows from call to call, so it packs and unpacks its arrays only once;
    in_place {output row: input row} names its carry, which a kernel may then update in
    place (``_pallas.pallas_program``; the same results). The other arguments as in ``leg_map``.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend = {backend!r}; expected one of {BACKENDS}")
    if isinstance(max_ops, bool) or not isinstance(max_ops, int) or max_ops < 1:
        raise ValueError(f"max_ops = {max_ops!r}; expected a positive integer")
    leaves, treedef = jax.tree.flatten(shapes)
    with kernel_trace():
        closed, out_shape = jax.make_jaxpr(lambda *flat: fn(*jax.tree.unflatten(treedef, flat)),
                                           return_shape=True)(*leaves)
    out_leaves = jax.tree.leaves(out_shape)
    consts = [const_array(c) for c in closed.consts]

    def program(width, load):
        """The jaxpr on leg vectors of size width, load(n) reading input row n; the output rows."""
        ev, ins, at = Evaluator(width), [], 0
        for aval in leaves:
            arr = np.empty(aval.shape, object)
            for idx in np.ndindex(aval.shape):
                row = load(at)
                arr[idx] = row != 0 if aval.dtype == np.bool_ else row
                at += 1
            ins.append(arr)
        outs = ev.run(closed.jaxpr, consts, ins)
        return [ev.vector(x, aval.dtype).astype(storage(aval.dtype)) for arr, aval in zip(outs, out_leaves)
                for x in arr.flat]

    in_types = [storage(aval.dtype) for aval in leaves for _ in range(math.prod(aval.shape))]
    out_types = [storage(aval.dtype) for aval in out_leaves for _ in range(math.prod(aval.shape))]
    for n, m in (in_place or {}).items():
        if not (0 <= n < len(out_types) and 0 <= m < len(in_types)) or out_types[n] != in_types[m]:
            raise ValueError(f"in_place = {{{n}: {m}, ...}}; expected output rows (of {len(out_types)}) "
                             f"mapped to input rows (of {len(in_types)}) of the same dtype")
    flat = None
    if backend == "pallas" or budget is not None:  # one 1-D operand a row: each load a contiguous run of legs
        flat = jax.make_jaxpr(lambda *rows: program(block, rows.__getitem__))(
            *[jax.ShapeDtypeStruct((block,), t) for t in in_types])
        if budget is not None and len(flat.jaxpr.eqns) > budget:
            raise OverBudget(f"{len(flat.jaxpr.eqns)} operations on leg vectors, over the kernels' budget of "
                             f"{budget}")

    programs = {}  # legs -> pallas_program's run

    def run(rows: list) -> list:
        legs = rows[0].shape[0]
        if len(rows) != len(in_types) or any(r.shape != (legs,) for r in rows):
            raise ValueError(f"rows: expected {len(in_types)} rows of the same shape (legs,); got "
                             f"{len(rows)} of shapes {sorted({r.shape for r in rows})}")
        if backend == "xla":
            return program(legs, rows.__getitem__)
        if legs % block:
            raise ValueError(f"legs = {legs}; expected a multiple of block = {block} for backend 'pallas'")
        if legs not in programs:  # built once per batch size: a loop's steps reuse its kernels
            programs[legs] = pallas_program(flat, legs, block, interpret, compiler_params, max_ops, in_place)
        return programs[legs](list(rows))

    return run, out_shape


def leg_map(fn: Callable, *args, backend: str = "pallas", block: int = 128, interpret: bool = False,
            compiler_params=None, max_ops: int = KERNEL_OPS, budget: int | None = None):
    """``jax.vmap(fn)(*args)`` evaluated element by element over the legs (the leading axis of every leaf).

    Args:
      fn: a function of one leg's arrays (pytrees) returning a pytree of arrays.
      *args: pytrees whose leaves all have the same leading size L (the legs).
      backend: "pallas" (Pallas kernels; L must be a multiple of block) or
        "xla" (the same elementwise program left to XLA).
      block: legs per Pallas program instance.
      interpret: run the Pallas kernels in interpret mode (CPU tests).
      compiler_params: passed to ``pallas_call``; default Triton's (``pallas.triton.CompilerParams()``).
      max_ops: most operations on leg vectors per Pallas kernel. A longer
        program runs as a chain of kernels that pass the values live across
        each cut through memory: Triton's compile time grows faster than the
        kernel's length, and the traffic is small next to the arithmetic.
      budget: most operations on leg vectors in all (``OverBudget`` beyond), or None.

    Returns the pytree fn returns, with the legs leading.
    """
    leaves = jax.tree.leaves(args)
    legs = leaves[0].shape[0]
    if any(x.shape[:1] != (legs,) for x in leaves):
        raise ValueError(f"args: every leaf must lead with the legs axis ({legs}); got "
                         f"{sorted({x.shape for x in leaves})}")
    run, out_shape = row_map(fn, *one_leg(args), backend=backend, block=block, interpret=interpret,
                             compiler_params=compiler_params, max_ops=max_ops, budget=budget)
    return tree_of(run(rows_of(args)), out_shape, (legs,))
