"""The flat program as a chain of Pallas kernels, each a run of equations for a block of legs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg._kernel._compat import Literal, closed_fun, dead_code_removed, remember_no_tt_module
from jaxleg._kernel._partition import constants, cuts as cuts_of

SEGMENT = 32  # equations between a kernel's loads and stores (``_kernel_body``)


def storage(dtype) -> np.dtype:
    """How a leaf of dtype travels in and out of the kernel: bools as int32 (Triton has no i1 memory)."""
    return np.dtype(np.int32) if np.dtype(dtype) == np.bool_ else np.dtype(dtype)


def pallas_program(flat, legs: int, block: int, interpret: bool, compiler_params, max_ops: int,
                   in_place: dict | None = None):
    """flat (a jaxpr over (block,) leg vectors) as a chain of Pallas kernels for legs legs: run(in_arrays), the
    program on (legs,) arrays, returning its outputs. Built once and run many times (a loop's steps).

    A kernel per run of equations (``_partition.cuts``). The values that cross a cut
    are rows of (rows, legs) arrays in memory between kernels, one array a kernel and
    storage dtype (bools as int32), so a kernel has a few operands, not one a value;
    the program's inputs and outputs are (legs,) arrays of their own. Values that
    depend on no input are recomputed in each kernel that uses them instead.

    in_place {output n: input m} (a loop's carry) lets the kernel that makes output n
    write it over input m's array where that kernel is input m's last reader and
    loads it before storing output n (``_overwritable``): inside a loop XLA then
    need not copy the new value into the carry's buffer. The results are the same.

    In Pallas' interpreter (CPU tests) each kernel is a compiled program of its own: called outside jit, a
    robot's long chain compiles kernel by kernel, not as one program XLA's CPU compiler cannot take.
    """
    from jax.experimental import pallas as pl
    from jax.experimental.pallas import triton as pltriton
    if not interpret:
        remember_no_tt_module()
        if compiler_params is None:  # Triton by name: JAX's default GPU lowering may be Mosaic GPU
            compiler_params = pltriton.CompilerParams()
    jaxpr = dead_code_removed(flat.jaxpr)
    if any(np.ndim(c) for c in flat.consts):
        raise NotImplementedError("leg_map: the kernel's program captured an array constant")
    consts = dict(zip(jaxpr.constvars, [np.asarray(c) for c in flat.consts]))
    const = constants(jaxpr)
    const_eqns = [eqn for eqn in jaxpr.eqns if all(v in const for v in eqn.outvars)]
    work = [eqn for eqn in jaxpr.eqns if not all(v in const for v in eqn.outvars)]
    cuts = cuts_of(work, jaxpr.outvars, const, max_ops)

    def as_fun(eqns, ins, outs):
        """eqns as a function of ins returning outs, with the constants' equations it needs in front."""
        uses = [v for eqn in eqns for v in eqn.invars] + list(outs)
        needed = {v for v in uses if not isinstance(v, Literal) and v in const}
        for eqn in reversed(const_eqns):
            if any(v in needed for v in eqn.outvars):
                needed.update(v for v in eqn.invars if not isinstance(v, Literal))
        eqns = [eqn for eqn in const_eqns if any(v in needed for v in eqn.outvars)] + list(eqns)
        return closed_fun(consts, ins, outs, eqns)

    runs = list(zip(cuts[:-1], cuts[1:]))
    needed_after = _used_after([work[lo:hi] for lo, hi in runs], jaxpr.outvars)
    loop_outs = {v for v in jaxpr.outvars if not isinstance(v, Literal)}
    overwrites = {}  # an output variable -> the input variable whose array it may overwrite
    for n, m in (in_place or {}).items():
        v, u = jaxpr.outvars[n], jaxpr.invars[m]
        if not isinstance(v, Literal) and v not in jaxpr.invars and u not in overwrites.values():
            overwrites.setdefault(v, u)
    own = set(jaxpr.invars)  # a value in a (legs,) array of its own
    stacked = {}  # a value that crosses a cut: (its stack's key, its row); a stack is one kernel's of one dtype
    stack_rows = {}  # key -> rows
    kernels = []  # (call, call compiled alone, its own inputs, its stacks' keys, its own outputs, its new stacks)
    row_spec = pl.BlockSpec((block,), lambda i: (i,))
    stack_spec = lambda rows: pl.BlockSpec((rows, block), lambda i: (0, i))  # every row, block legs
    for n, ((lo, hi), after) in enumerate(zip(runs, needed_after)):
        eqns = work[lo:hi]
        made = {v for eqn in eqns for v in eqn.outvars}
        ins = list(dict.fromkeys(v for eqn in eqns for v in eqn.invars
                                 if not isinstance(v, Literal) and v not in made and v not in const))
        outs = [v for eqn in eqns for v in eqn.outvars if v in after]
        own_ins = [v for v in ins if v in own]
        stack_ins = list(dict.fromkeys(stacked[v][0] for v in ins if v not in own))
        own_outs = [v for v in outs if v in loop_outs]
        new_stacks = {}
        for v in outs:
            if v not in loop_outs:
                new_stacks.setdefault((n, storage(v.aval.dtype)), []).append(v)
        stacked.update((v, (key, row)) for key, vs in new_stacks.items() for row, v in enumerate(vs))
        pairs = {v: overwrites[v] for v in own_outs if v in overwrites and overwrites[v] in own_ins
                 and overwrites[v] not in after}
        pairs = _overwritable(eqns, pairs)
        aliases = {own_ins.index(u): own_outs.index(v) for v, u in pairs.items()}
        refs = own_ins + stack_ins + own_outs + list(new_stacks)
        at = {key: i for i, key in enumerate(refs)}
        place = {v: (at[stacked[v][0]], stacked[v][1]) if v in stacked else (at[v], None) for v in ins + outs}
        kernel = _kernel_body(eqns, ins, outs, place, const, lambda outs: as_fun([], [], outs)())
        call = pl.pallas_call(
            kernel, grid=(legs // block,),
            in_specs=[row_spec] * len(own_ins) + [stack_spec(stack_rows[key]) for key in stack_ins],
            out_specs=[row_spec] * len(own_outs) + [stack_spec(len(vs)) for vs in new_stacks.values()],
            out_shape=[jax.ShapeDtypeStruct((legs,), storage(v.aval.dtype)) for v in own_outs]
            + [jax.ShapeDtypeStruct((len(vs), legs), dtype) for (_, dtype), vs in new_stacks.items()],
            input_output_aliases=aliases, name=f"leg_map_{n}", interpret=interpret,
            compiler_params=compiler_params,
        )
        kernels.append((call, jax.jit(call) if interpret else call, own_ins, stack_ins, own_outs, list(new_stacks)))
        own.update(own_outs)
        stack_rows.update((key, len(vs)) for key, vs in new_stacks.items())
    constant_outs = [v for v in jaxpr.outvars if not isinstance(v, Literal) and v in const]

    def run(in_arrays: list) -> list:
        arrays, stacks = dict(zip(jaxpr.invars, in_arrays)), {}
        traced = any(isinstance(x, jax.core.Tracer) for x in in_arrays)  # inside jit: the kernels inline
        for call, alone, own_ins, stack_ins, own_outs, new_stacks in kernels:
            results = (call if traced else alone)(*[arrays[v] for v in own_ins], *[stacks[key] for key in stack_ins])
            arrays.update(zip(own_outs, results))
            stacks.update(zip(new_stacks, results[len(own_outs):]))
        arrays.update(zip(constant_outs, [jnp.tile(x, legs // block) for x in as_fun([], [], constant_outs)()]))
        return [jnp.full((legs,), v.val) if isinstance(v, Literal) else arrays[v] for v in jaxpr.outvars]
    return run


def _used_after(parts: list, outs) -> list[set]:
    """For each run of equations in parts, the variables that a later run or outs reads."""
    used_after, later = [], {v for v in outs if not isinstance(v, Literal)}
    for part in reversed(parts):
        used_after.insert(0, set(later))
        later.update(v for eqn in part for v in eqn.invars if not isinstance(v, Literal))
    return used_after


def _segments(eqns, segment: int = SEGMENT) -> list:
    """A kernel's equations in the runs between its loads and stores (``_kernel_body``)."""
    return [eqns[lo:lo + segment] for lo in range(0, len(eqns), segment)]


def _overwritable(eqns, pairs: dict, segment: int = SEGMENT) -> dict:
    """The pairs {output variable: input variable} of a kernel of eqns where the output may overwrite the
    input's array: each program loads the input's block (at its first use) no later than it stores the
    output's (after the run that makes it), as ``_kernel_body`` emits them.

    That order is a thread's: it holds for the block as long as Triton gives both rows (the same
    shape, dtype and contiguity) the same layout, each element one thread's to load and store. An
    assumption: were it false, ``benchmarks/kernel_agreement.py`` on a GPU would show the legs differ."""
    parts = _segments(eqns, segment)
    first_use, made_in = {}, {}
    for n, part in enumerate(parts):
        for eqn in part:
            first_use.update((v, n) for v in eqn.invars if not isinstance(v, Literal) and v not in first_use)
            made_in.update((v, n) for v in eqn.outvars)
    return {v: u for v, u in pairs.items() if u in first_use and first_use[u] <= made_in[v]}


def _kernel_body(eqns, ins, outs, place: dict, const: set, constant_values, segment: int = SEGMENT):
    """The kernel of eqns: refs -> stores, emitted segment by segment; place[v] = (v's ref, its row in a
    stack, or None for a ref of its own), for each of ins and outs.

    Each run of ``segment`` equations loads the inputs it is the first to use just before
    it and stores the outputs it makes just after it, so a value is a register of the
    leg's thread from its first use to its last, not from the kernel's start to its end
    as emitted (ptxas spills past 255 registers; whether it keeps this order is not
    measured). The constants come first: they are immediates.
    """
    parts = _segments(eqns, segment)
    made_by = [[v for eqn in part for v in eqn.outvars] for part in parts]
    used_after = _used_after(parts, outs)
    needed = list(dict.fromkeys(v for eqn in eqns for v in eqn.invars
                                if not isinstance(v, Literal) and v in const))

    def kernel(*refs):
        def view(v):  # (v's ref, where in it)
            ref, row = place[v]
            return refs[ref], (... if row is None else row)

        values = dict(zip(needed, constant_values(needed)))
        stored = set(outs)
        for part, made, after in zip(parts, made_by, used_after):
            inside = set(made)
            part_ins = list(dict.fromkeys(v for eqn in part for v in eqn.invars
                                          if not isinstance(v, Literal) and v not in inside))
            for v in part_ins:
                if v not in values:
                    ref, at = view(v)
                    values[v] = ref[at] != 0 if v.aval.dtype == np.bool_ else ref[at]
            part_outs = [v for v in made if v in after]
            run = closed_fun({}, part_ins, part_outs, part)
            values.update(zip(part_outs, run(*[values[v] for v in part_ins])))
            for v in part_outs:
                if v in stored:
                    ref, at = view(v)
                    ref[at] = values[v].astype(ref.dtype)
    return kernel
