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
registers; only the values live across a cut go through memory. Triton's
compile time grows faster than a kernel's length: on an H100 with jax 0.11.2
the closed loop's control step compiled in 46 s as one kernel, 6 s as five.
With ``backend="xla"`` the program is left to XLA's fusion.

Only fixed-trip loops, elementwise primitives, shape manipulation, and gathers
at constant indices are supported: enough for the closed loop's step (see
``_OPS``). Anything else raises NotImplementedError naming the primitive.
"""

from __future__ import annotations

import functools
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend import core as jax_core
from jax.extend.core import Literal

BACKENDS = ("pallas", "xla")
KERNEL_OPS = 1000  # leg_map's default max_ops
_ELEMENTWISE = {
    "abs", "add", "and", "convert_element_type", "cos", "div", "eq", "exp", "ge", "gt", "integer_pow", "is_finite",
    "le", "log", "lt", "max", "min", "mul", "ne", "neg", "not", "or", "rsqrt", "select_n", "sign", "sin", "sqrt",
    "square", "stop_gradient", "sub", "tanh", "exp2", "log1p", "expm1", "pow", "xor", "floor", "ceil",
}


def _is_const(x) -> bool:
    return isinstance(x, np.generic)


def _filled(shape, value) -> np.ndarray:
    """An object array of shape holding value everywhere (np.full would turn numpy scalars into Python ones)."""
    out = np.empty(shape, object)
    for idx in np.ndindex(shape):
        out[idx] = value
    return out


def _const_array(value) -> np.ndarray:
    """A concrete array as an object array of numpy scalars."""
    value = np.asarray(value)
    out = np.empty(value.shape, object)
    for idx in np.ndindex(value.shape):
        out[idx] = value[idx]
    return out


class _Evaluator:
    """Evaluates jaxprs on object arrays whose elements are numpy scalars or (B,) leg vectors."""

    def __init__(self, legs: int):
        self.legs = legs

    def vector(self, x, dtype):
        """Element x as a (B,) vector of dtype."""
        if _is_const(x):
            return jnp.full((self.legs,), x, dtype)
        return x

    # --- elementwise -------------------------------------------------------------------------------------
    def elementwise(self, prim, args, params, dtype):
        name = prim.name
        if all(_is_const(a) for a in args):
            with jax.ensure_compile_time_eval(), jax.default_device(jax.devices("cpu")[0]):
                out = prim.bind(*[jnp.asarray(a) for a in args], **params)
            return np.asarray(out)[()]
        if name in ("mul", "add", "sub") and len(args) == 2:
            a, b = args
            zero = lambda x: _is_const(x) and x == 0
            one = lambda x: _is_const(x) and x == 1
            if name == "mul" and (zero(a) or zero(b)):
                return np.zeros((), dtype)[()]
            if name == "mul" and one(a):
                return b
            if name == "mul" and one(b):
                return a
            if name == "add" and zero(a):
                return b
            if name in ("add", "sub") and zero(b):
                return a
        if name == "select_n" and _is_const(args[0]):
            return args[1 + int(args[0])]
        if name in ("stop_gradient",):
            return args[0]
        if name == "is_finite":  # as abs(x) < inf: Triton has no isfinite
            return jnp.abs(args[0]) < jnp.inf
        if name == "integer_pow":
            y, x = params["y"], args[0]
            if y == 2:
                return x * x
            if y == 3:
                return x * x * x
        # Scalars (a loop's index) are widened too: Triton wants every operand the block's shape.
        args = [jnp.broadcast_to(a, (self.legs,)) if not _is_const(a) and a.shape == () else a for a in args]
        operand_dtypes = [np.asarray(a).dtype if _is_const(a) else a.dtype for a in args]
        if name == "select_n":
            vec = [self.vector(args[0], operand_dtypes[0])] + [self.vector(a, dtype) for a in args[1:]]
        else:
            vec = [self.vector(a, d) for a, d in zip(args, operand_dtypes)]
        return prim.bind(*vec, **params)

    # --- reductions and products ---------------------------------------------------------------------------
    def binary(self, name, a, b, dtype):
        return self.elementwise(getattr(jax.lax, f"{name}_p"), [a, b], {}, dtype)

    def reduce(self, name, x: np.ndarray, axes, dtype):
        if not axes:
            return x
        moved = np.moveaxis(x, axes, list(range(x.ndim - len(axes), x.ndim)))
        keep = moved.shape[:x.ndim - len(axes)]
        flat = moved.reshape(keep + (-1,))
        out = np.empty(keep, object)
        for idx in np.ndindex(keep):
            out[idx] = functools.reduce(lambda a, b: self.binary(name, a, b, dtype), list(flat[idx]))
        return out

    def dot_general(self, lhs, rhs, params, dtype):
        (lc, rc), (lb, rb) = params["dimension_numbers"]
        lf = [d for d in range(lhs.ndim) if d not in lc and d not in lb]
        rf = [d for d in range(rhs.ndim) if d not in rc and d not in rb]
        lt = np.transpose(lhs, list(lb) + lf + list(lc))
        rt = np.transpose(rhs, list(rb) + list(rc) + rf)
        batch = lt.shape[:len(lb)]
        nb, k = math.prod(batch), math.prod(lhs.shape[d] for d in lc)
        m, n = math.prod(lhs.shape[d] for d in lf), math.prod(rhs.shape[d] for d in rf)
        l3, r3 = lt.reshape(nb, m, k), rt.reshape(nb, k, n)
        out = np.empty((nb, m, n), object)
        for b in range(nb):
            for i in range(m):
                for j in range(n):
                    terms = [self.binary("mul", l3[b, i, c], r3[b, c, j], dtype) for c in range(k)]
                    out[b, i, j] = (functools.reduce(lambda x, y: self.binary("add", x, y, dtype), terms)
                                    if terms else np.zeros((), dtype)[()])
        return out.reshape(batch + tuple(lhs.shape[d] for d in lf) + tuple(rhs.shape[d] for d in rf))

    # --- the interpreter ------------------------------------------------------------------------------------
    def run(self, jaxpr, consts, args):
        env = {}
        read = lambda v: _const_array(np.asarray(v.val, v.aval.dtype)) if isinstance(v, Literal) else env[v]
        for v, x in zip(jaxpr.constvars, consts):
            env[v] = x
        for v, x in zip(jaxpr.invars, args):
            env[v] = x
        live = _live_vars(jaxpr)
        for eqn in jaxpr.eqns:
            if not any(v in live for v in eqn.outvars):
                continue
            outs = self.eqn(eqn, [read(v) for v in eqn.invars])
            for v, x in zip(eqn.outvars, outs):
                env[v] = x
        return [read(v) for v in jaxpr.outvars]

    def eqn(self, eqn, ins):
        prim, params = eqn.primitive, eqn.params
        name = prim.name
        out_avals = [v.aval for v in eqn.outvars]
        dtype = out_avals[0].dtype if out_avals else None
        if name in _ELEMENTWISE:
            shape = out_avals[0].shape
            out = np.empty(shape, object)
            ins = [np.broadcast_to(x, shape) for x in ins]
            for idx in np.ndindex(shape):
                out[idx] = self.elementwise(prim, [x[idx] for x in ins], params, dtype)
            return [out]
        if name in _OPS:
            return _OPS[name](self, ins, params, out_avals)
        if name in ("jit", "pjit", "closed_call", "core_call", "remat", "checkpoint", "custom_jvp_call",
                    "custom_vjp_call", "custom_vjp_call_jaxpr"):
            closed = params.get("jaxpr", params.get("call_jaxpr", params.get("fun_jaxpr")))
            inner = closed.jaxpr if hasattr(closed, "jaxpr") else closed
            consts = [_const_array(c) for c in getattr(closed, "consts", [])]
            n = len(inner.invars)
            return self.run(inner, consts, ins[-n:] if len(ins) > n else ins)
        if name == "optimization_barrier":
            return ins
        if name == "cond":
            return self.cond(ins, params)
        if name == "scan":
            return self.scan(ins, params)
        raise NotImplementedError(f"leg_map: primitive {name!r} is not supported (params {sorted(params)})")

    def select(self, pred, false, true, dtype):
        return self.elementwise(jax.lax.select_n_p, [pred, false, true], {}, dtype)

    def cond(self, ins, params):
        index, operands = ins[0][()], ins[1:]
        branches = params["branches"]
        run = lambda br: self.run(br.jaxpr, [_const_array(c) for c in br.consts], operands)
        if _is_const(index):
            return run(branches[int(np.clip(index, 0, len(branches) - 1))])
        results = [run(br) for br in branches]
        outs = []
        for parts, aval in zip(zip(*results), branches[0].out_avals):
            out = np.empty(parts[0].shape, object)
            for idx in np.ndindex(out.shape):
                out[idx] = self.elementwise(jax.lax.select_n_p, [index] + [p[idx] for p in parts], {}, aval.dtype)
            outs.append(out)
        return outs

    def scan(self, ins, params):
        closed, length = params["jaxpr"], params["length"]
        n_consts, n_carry = _scan_layout(params, ins, closed.jaxpr)
        consts, carry, xs = ins[:n_consts], ins[n_consts:n_consts + n_carry], ins[n_consts + n_carry:]
        body_consts = [_const_array(c) for c in closed.consts]
        order = range(length - 1, -1, -1) if params["reverse"] else range(length)
        ys_avals = [v.aval for v in closed.jaxpr.outvars[n_carry:]]
        carry_avals = [v.aval for v in closed.jaxpr.outvars[:n_carry]]

        # The carry becomes leg vectors; xs and ys are indexed by a chain of selects on the loop index.
        shapes = [c.shape for c in carry]
        flat = lambda arrays, avals: [self.vector(x, a.dtype) for arr, a in zip(arrays, avals) for x in arr.flat]

        def unflat(values, shapes_):
            out, at = [], 0
            for s in shapes_:
                size = math.prod(s)
                arr = np.empty(s, object)
                for n, idx in enumerate(np.ndindex(s)):
                    arr[idx] = values[at + n]
                out.append(arr)
                at += size
            return out

        def pick(i, arr, dtype):
            """arr[i] for a traced loop index i."""
            out = np.empty(arr.shape[1:], object)
            for idx in np.ndindex(out.shape):
                value = arr[(length - 1,) + idx]
                for j in range(length - 2, -1, -1):
                    value = self.select(i == j, value, arr[(j,) + idx], dtype)
                out[idx] = value
            return out

        ys_shapes = [(length,) + a.shape for a in ys_avals]
        ys0 = [_filled(s, np.zeros((), a.dtype)[()]) for s, a in zip(ys_shapes, ys_avals)]

        def body(step, state):
            carry_flat, ys_flat = state
            i = order[0] + (-step if params["reverse"] else step)
            c = unflat(carry_flat, shapes)
            x = [pick(i, a, v.aval.dtype) for a, v in zip(xs, closed.jaxpr.invars[n_consts + n_carry:])]
            outs = self.run(closed.jaxpr, body_consts, consts + c + x)
            ys = unflat(ys_flat, ys_shapes)
            for y, new, aval in zip(ys, outs[n_carry:], ys_avals):
                for j in range(length):
                    for idx in np.ndindex(new.shape):
                        y[(j,) + idx] = self.select(i == j, y[(j,) + idx], new[idx], aval.dtype)
            return flat(outs[:n_carry], carry_avals), flat(ys, ys_avals)

        state = (flat(carry, carry_avals), flat(ys0, ys_avals))
        carry_flat, ys_flat = jax.lax.fori_loop(0, length, body, state)
        return unflat(carry_flat, shapes) + unflat(ys_flat, ys_shapes)


def _scan_layout(params, ins, body) -> tuple[int, int]:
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


def _live_vars(jaxpr) -> set:
    live = {v for v in jaxpr.outvars if not isinstance(v, Literal)}
    for eqn in reversed(jaxpr.eqns):
        if any(v in live for v in eqn.outvars):
            live.update(v for v in eqn.invars if not isinstance(v, Literal))
    return live


def _gather(ev, ins, params, avals):
    operand, indices = ins
    dn = params["dimension_numbers"]
    if dn.offset_dims or tuple(dn.collapsed_slice_dims) != tuple(range(operand.ndim)) or \
            tuple(dn.start_index_map) != tuple(range(operand.ndim)):
        raise NotImplementedError(f"leg_map: gather with dimension numbers {dn} (only pointwise gathers)")
    out = np.empty(avals[0].shape, object)
    for idx in np.ndindex(out.shape):
        where = tuple(int(indices[idx + (d,)]) for d in range(operand.ndim))
        out[idx] = operand[where]
    return [out]


def _pad(ev, ins, params, avals):
    operand, value = ins
    if any(interior for _, _, interior in params["padding_config"]):
        raise NotImplementedError("leg_map: pad with interior padding")
    out = _filled(avals[0].shape, value[()])
    src = tuple(slice(lo if lo >= 0 else 0, None) for lo, _, _ in params["padding_config"])
    cut = tuple(slice(-lo if lo < 0 else 0, operand.shape[d] - (-hi if hi < 0 else 0))
                for d, (lo, hi, _) in enumerate(params["padding_config"]))
    block = operand[cut]
    out[tuple(slice(s.start, s.start + block.shape[d]) for d, s in enumerate(src))] = block
    return [out]


def _broadcast_in_dim(ev, ins, params, avals):
    x = ins[0]
    shape = [1] * len(params["shape"])
    for d, size in zip(params["broadcast_dimensions"], x.shape):
        shape[d] = size
    return [np.array(np.broadcast_to(x.reshape(shape), params["shape"]), object)]


def _slice(ev, ins, params, avals):
    strides = params["strides"] or (1,) * ins[0].ndim
    return [ins[0][tuple(slice(a, b, s) for a, b, s in zip(params["start_indices"], params["limit_indices"], strides))]]


def _split(ev, ins, params, avals):
    cuts = np.cumsum(params["sizes"])[:-1]
    return list(np.split(ins[0], cuts, axis=params["axis"]))


def _iota(ev, ins, params, avals):
    shape, d = params["shape"], params["dimension"]
    values = np.broadcast_to(np.arange(shape[d], dtype=params["dtype"]).reshape(
        [-1 if i == d else 1 for i in range(len(shape))]), shape)
    return [_const_array(values)]


def _platform_index(ev, ins, params, avals):
    # The kernel runs on an accelerator that no branch names specially: take the default branch.
    platforms = params["platforms"]
    default = next((i for i, p in enumerate(platforms) if p is None), len(platforms) - 1)
    return [_const_array(np.asarray(default, np.int32))]


_OPS = {
    "broadcast_in_dim": _broadcast_in_dim,
    "reshape": lambda ev, ins, p, a: [ins[0].reshape(p["new_sizes"])],
    "squeeze": lambda ev, ins, p, a: [np.squeeze(ins[0], axis=tuple(p["dimensions"]))],
    "expand_dims": lambda ev, ins, p, a: [np.expand_dims(ins[0], tuple(p["dimensions"]))],
    "transpose": lambda ev, ins, p, a: [np.transpose(ins[0], p["permutation"])],
    "slice": _slice,
    "concatenate": lambda ev, ins, p, a: [np.concatenate(ins, axis=p["dimension"])],
    "stack": lambda ev, ins, p, a: [np.stack(ins, axis=p["axis"])],
    "split": _split,
    "unstack": lambda ev, ins, p, a: [np.take(ins[0], [i], axis=p["axis"]).reshape(aval.shape)
                                      for i, aval in enumerate(a)],
    "pad": _pad,
    "iota": _iota,
    "gather": _gather,
    "platform_index": _platform_index,
    "copy": lambda ev, ins, p, a: ins,
    "reduce_sum": lambda ev, ins, p, a: [ev.reduce("add", ins[0], p["axes"], a[0].dtype)],
    "reduce_max": lambda ev, ins, p, a: [ev.reduce("max", ins[0], p["axes"], a[0].dtype)],
    "reduce_min": lambda ev, ins, p, a: [ev.reduce("min", ins[0], p["axes"], a[0].dtype)],
    "reduce_and": lambda ev, ins, p, a: [ev.reduce("and", ins[0], p["axes"], a[0].dtype)],
    "reduce_or": lambda ev, ins, p, a: [ev.reduce("or", ins[0], p["axes"], a[0].dtype)],
    "dot_general": lambda ev, ins, p, a: [ev.dot_general(ins[0], ins[1], p, a[0].dtype)],
}


def _storage(dtype) -> np.dtype:
    """How a leaf of dtype travels in and out of the kernel: bools as int32 (Triton has no i1 memory)."""
    return np.dtype(np.int32) if np.dtype(dtype) == np.bool_ else np.dtype(dtype)


def _pack(leaves, legs):
    """Leaves (legs, ...) -> {storage dtype: (rows, legs)} and, per leaf, (storage dtype, first row, shape, dtype)."""
    groups, where = {}, []
    for x in leaves:
        key = _storage(x.dtype)
        rows = x.reshape(legs, -1).astype(key).T
        start = sum(g.shape[0] for g in groups.get(key, []))
        groups.setdefault(key, []).append(rows)
        where.append((key, start, x.shape[1:], x.dtype))
    return {k: jnp.concatenate(v) for k, v in groups.items()}, where


def _size(jaxpr) -> int:
    """Equations in jaxpr, counting those of the loops and calls inside it."""
    return sum(_eqn_size(eqn) for eqn in jaxpr.eqns)


def _eqn_size(eqn) -> int:
    return 1 + sum(_size(sub) for sub in jax_core.jaxprs_in_params(eqn.params))


def _constants(jaxpr) -> set:
    """The variables of jaxpr that depend on no input (a constant's broadcast and what follows from it)."""
    const = set(jaxpr.constvars)
    for eqn in jaxpr.eqns:
        if not any(True for _ in jax_core.jaxprs_in_params(eqn.params)) and \
                all(isinstance(v, Literal) or v in const for v in eqn.invars):
            const.update(eqn.outvars)
    return const


def _cuts(eqns, outvars, free: set, max_ops: int) -> list[int]:
    """Where to cut eqns into runs of at most max_ops (an equation larger than that stands alone).

    Each run becomes one kernel, and every value defined before a cut and used after
    it, unless free (recomputed where needed), goes through memory; so within the
    second half of each run's allowance the cut goes where the fewest such values
    are live. Returns the run boundaries, from 0 to len(eqns).
    """
    defined, last_use = {}, {}
    for n, eqn in enumerate(eqns):
        last_use.update((v, n) for v in eqn.invars if not isinstance(v, Literal))
        defined.update((v, n) for v in eqn.outvars if v not in free)
    last_use.update((v, len(eqns)) for v in outvars if not isinstance(v, Literal))
    live = np.zeros(len(eqns) + 1, int)  # live[p]: values defined before equation p and used at or after it
    for v, n in defined.items():
        live[n + 1:last_use.get(v, n) + 1] += 1
    sizes = [_eqn_size(eqn) for eqn in eqns]
    cuts = [0]
    while cuts[-1] < len(eqns):
        start = end = cuts[-1]
        total, window = 0, []
        while end < len(eqns) and (end == start or total + sizes[end] <= max_ops):
            total += sizes[end]
            end += 1
            if total >= max_ops // 2:
                window.append(end)
        cuts.append(min(window, key=lambda p: (live[p], -p)) if end < len(eqns) and window else end)
    return cuts


def _pallas_program(flat, in_arrays: list, block: int, interpret: bool, compiler_params, max_ops: int) -> list:
    """Run flat (a jaxpr over (block,) leg vectors) on (legs,) arrays as a chain of Pallas kernels.

    A kernel per run of equations (``_cuts``). The values that cross a cut are
    (legs,) arrays in memory between kernels, bools as int32; values that depend
    on no input are recomputed in each kernel that uses them instead.
    """
    from jax.experimental import pallas as pl
    jaxpr, legs = flat.jaxpr, in_arrays[0].shape[0]
    if any(np.ndim(c) for c in flat.consts):
        raise NotImplementedError("leg_map: the kernel's program captured an array constant")
    consts = dict(zip(jaxpr.constvars, [np.asarray(c) for c in flat.consts]))
    const = _constants(jaxpr)
    const_eqns = [eqn for eqn in jaxpr.eqns if all(v in const for v in eqn.outvars)]
    work = [eqn for eqn in jaxpr.eqns if not all(v in const for v in eqn.outvars)]
    cuts = _cuts(work, jaxpr.outvars, const, max_ops)

    def as_fun(eqns, ins, outs):
        """eqns as a function of ins returning outs, with the constants' equations it needs in front."""
        uses = [v for eqn in eqns for v in eqn.invars] + list(outs)
        needed = {v for v in uses if not isinstance(v, Literal) and v in const}
        for eqn in reversed(const_eqns):
            if any(v in needed for v in eqn.outvars):
                needed.update(v for v in eqn.invars if not isinstance(v, Literal))
        eqns = [eqn for eqn in const_eqns if any(v in needed for v in eqn.outvars)] + list(eqns)
        info = jax_core.DebugInfo("leg_map", "kernel", None, None)
        return jax_core.jaxpr_as_fun(jax_core.ClosedJaxpr(
            jax_core.Jaxpr(list(consts), ins, outs, eqns, debug_info=info), list(consts.values())))

    runs = list(zip(cuts[:-1], cuts[1:]))
    needed_after, later = [], {v for v in jaxpr.outvars if not isinstance(v, Literal)}
    for lo, hi in reversed(runs):
        needed_after.insert(0, set(later))
        later.update(v for eqn in work[lo:hi] for v in eqn.invars if not isinstance(v, Literal))
    arrays = dict(zip(jaxpr.invars, in_arrays))
    spec = pl.BlockSpec((block,), lambda i: (i,))
    for (lo, hi), after in zip(runs, needed_after):
        eqns = work[lo:hi]
        made = {v for eqn in eqns for v in eqn.outvars}
        ins = list(dict.fromkeys(v for eqn in eqns for v in eqn.invars
                                 if not isinstance(v, Literal) and v not in made and v not in const))
        outs = [v for eqn in eqns for v in eqn.outvars if v in after]
        run = as_fun(eqns, ins, outs)

        def kernel(*refs, run=run, ins=ins):
            values = run(*[ref[...] != 0 if v.aval.dtype == np.bool_ else ref[...] for v, ref in zip(ins, refs)])
            for value, ref in zip(values, refs[len(ins):]):
                ref[...] = value.astype(ref.dtype)

        results = pl.pallas_call(
            kernel, grid=(legs // block,), in_specs=[spec] * len(ins), out_specs=[spec] * len(outs),
            out_shape=[jax.ShapeDtypeStruct((legs,), _storage(v.aval.dtype)) for v in outs],
            interpret=interpret, **({"compiler_params": compiler_params} if compiler_params else {}))(
                *[arrays[v] for v in ins])
        arrays.update(zip(outs, results))
    constant_outs = [v for v in jaxpr.outvars if not isinstance(v, Literal) and v in const]
    arrays.update(zip(constant_outs, [jnp.tile(x, legs // block) for x in as_fun([], [], constant_outs)()]))
    return [jnp.full((legs,), v.val) if isinstance(v, Literal) else arrays[v] for v in jaxpr.outvars]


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
    consts = [_const_array(c) for c in closed.consts]

    def program(width, load):
        """Run the jaxpr on leg vectors of size width; load(key, row) reads an input row."""
        ev = _Evaluator(width)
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
            key = _storage(aval.dtype)
            rows.setdefault(key, []).extend(ev.vector(x, aval.dtype).astype(key) for x in arr.flat)
        return rows

    packed, where_in = _pack(leaves, legs)
    out_keys = []
    for aval in out_leaves:
        if _storage(aval.dtype) not in out_keys:
            out_keys.append(_storage(aval.dtype))
    out_rows = {k: sum(math.prod(a.shape) for a in out_leaves if _storage(a.dtype) == k) for k in out_keys}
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
        flat_out = _pallas_program(flat, [packed[k][r] for k, r in in_rows], block, interpret, compiler_params,
                                   max_ops)
        result, at = {}, 0
        for k in out_keys:
            result[k] = jnp.stack(flat_out[at:at + out_rows[k]])
            at += out_rows[k]

    outs, at = [], {k: 0 for k in out_keys}
    for aval in out_leaves:
        key, size = _storage(aval.dtype), math.prod(aval.shape)
        rows = result[key][at[key]:at[key] + size]
        at[key] += size
        outs.append(rows.T.reshape((legs,) + aval.shape).astype(aval.dtype))
    return jax.tree.unflatten(out_tree, outs)
