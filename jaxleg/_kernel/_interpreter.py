"""The interpreter: a one-leg jaxpr evaluated on object arrays whose elements are leg vectors.

Every element of every array becomes a (B,) vector over the legs, or a numpy scalar
where it is known at trace time: the program that comes out is elementwise on leg
vectors, with the constants folded in and work multiplied by a known zero dropped.
Only fixed-trip loops, elementwise primitives, shape manipulation and gathers at
constant indices are supported (``_shape_ops.OPS`` and the elementwise ones); anything else raises NotImplementedError
naming the primitive.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg._kernel._compat import CALLS, Literal, call_body, scan_layout
from jaxleg._kernel._shape_ops import OPS, const_array, filled, is_const

_ELEMENTWISE = {
    "abs", "add", "and", "convert_element_type", "cos", "div", "eq", "exp", "ge", "gt", "integer_pow", "is_finite",
    "le", "log", "lt", "max", "min", "mul", "ne", "neg", "not", "or", "rsqrt", "select_n", "sign", "sin", "sqrt",
    "square", "stop_gradient", "sub", "tanh", "exp2", "log1p", "expm1", "pow", "xor", "floor", "ceil",
}


def _integer_pow(x, y: int):
    """x ** y as XLA computes it (jax.lax's square-and-multiply), in x's dtype."""
    if y == 0:
        return np.ones((), x.dtype)[()]
    acc, n = None, abs(y)
    while n:
        if n & 1:
            acc = x if acc is None else acc * x
        n >>= 1
        if n:
            x = x * x
    return np.ones((), acc.dtype)[()] / acc if y < 0 else acc


def _exact_convert(x, dtype) -> bool:
    """Whether numpy's astype is XLA's convert_element_type here (no float to integer rounding questions)."""
    src, dst = np.dtype(x.dtype), np.dtype(dtype)
    return src == np.bool_ or dst == np.bool_ or (src.kind == dst.kind) or (src.kind in "iu" and dst.kind == "f")


# Constant folding in numpy where numpy's IEEE result is XLA's bit for bit (correctly rounded or exact): an
# eager XLA op on the CPU costs a dispatch and, per new primitive and dtype, a compile (about 0.5 s of the
# paper strategy's 4.2 s trace here). sin, exp and the like stay with XLA: their last bit is the library's.
_NUMPY = {
    "add": lambda a, b: a + b, "sub": lambda a, b: a - b, "mul": lambda a, b: a * b, "div": lambda a, b: a / b,
    "neg": lambda a: -a, "abs": np.abs, "sqrt": np.sqrt, "max": np.maximum, "min": np.minimum,
    "eq": np.equal, "ne": np.not_equal, "lt": np.less, "le": np.less_equal, "gt": np.greater,
    "ge": np.greater_equal, "and": np.logical_and, "or": np.logical_or, "not": np.logical_not,
    "is_finite": np.isfinite, "stop_gradient": lambda a: a,
}


def _subnormal(x) -> bool:
    return np.dtype(x.dtype).kind == "f" and x != 0 and abs(x) < np.finfo(x.dtype).tiny


def _fold(name, args, params, dtype):
    """The constant result of an elementwise primitive on numpy scalars, or None where XLA must compute it:
    also wherever an operand or the result is subnormal (XLA flushes those to zero in some primitives only)
    and for the max or min of two zeros of opposite sign."""
    if any(_subnormal(a) for a in args):
        return None
    if name in ("max", "min") and args[0] == args[1] and np.signbit(args[0]) != np.signbit(args[1]):
        return None  # max(0.0, -0.0): XLA's choice of zero is its own
    out = _fold_exact(name, args, params, dtype)
    return None if out is None or _subnormal(out) else out


def _fold_exact(name, args, params, dtype):
    kinds = {np.dtype(a.dtype).kind for a in args}
    if name in ("and", "or", "not") and kinds != {"b"}:
        return None  # bitwise on integers
    if name in ("div",) and kinds & set("iu"):
        return None  # integer division rounds toward zero in XLA
    with np.errstate(all="ignore"):
        if name in _NUMPY:
            return np.asarray(_NUMPY[name](*args), dtype)[()]
        if name == "integer_pow":
            return np.asarray(_integer_pow(args[0], params["y"]), dtype)[()]
        if name == "convert_element_type" and _exact_convert(args[0], dtype):
            return np.asarray(args[0]).astype(dtype)[()]
        if name == "select_n":
            return np.asarray(args[1 + int(args[0])], dtype)[()]
    return None


class Evaluator:
    """Evaluates jaxprs on object arrays whose elements are numpy scalars or (B,) leg vectors."""

    def __init__(self, legs: int):
        self.legs = legs

    def vector(self, x, dtype):
        """Element x as a (B,) vector of dtype."""
        if is_const(x):
            return jnp.full((self.legs,), x, dtype)
        return x

    # --- elementwise -------------------------------------------------------------------------------------
    def elementwise(self, prim, args, params, dtype):
        name = prim.name
        if all(is_const(a) for a in args):
            folded = _fold(name, args, params, dtype)
            if folded is not None:
                return folded
            with jax.ensure_compile_time_eval(), jax.default_device(jax.devices("cpu")[0]):
                out = prim.bind(*[jnp.asarray(a) for a in args], **params)
            return np.asarray(out)[()]
        if name in ("mul", "add", "sub") and len(args) == 2:
            a, b = args
            zero = lambda x: is_const(x) and x == 0
            one = lambda x: is_const(x) and x == 1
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
        if name == "select_n" and is_const(args[0]):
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
        args = [jnp.broadcast_to(a, (self.legs,)) if not is_const(a) and a.shape == () else a for a in args]
        operand_dtypes = [np.asarray(a).dtype if is_const(a) else a.dtype for a in args]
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
        read = lambda v: const_array(np.asarray(v.val, v.aval.dtype)) if isinstance(v, Literal) else env[v]
        for v, x in zip(jaxpr.constvars, consts):
            env[v] = x
        for v, x in zip(jaxpr.invars, args):
            env[v] = x
        live = live_vars(jaxpr)
        for eqn in jaxpr.eqns:
            if not any(v in live for v in eqn.outvars):
                continue
            outs = self.eqn(eqn, [read(v) for v in eqn.invars])
            for v, x in zip(eqn.outvars, outs):
                env[v] = x
        return [read(v) for v in jaxpr.outvars]

    def eqn(self, eqn, ins):
        prim, params = eqn.primitive, eqn.params
        if prim.name == "add_any":  # the sum of tangents that jacfwd and jvp write: an add
            prim = jax.lax.add_p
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
        if name in OPS:
            return OPS[name](self, ins, params, out_avals)
        if name in CALLS:
            inner, consts = call_body(params)
            n = len(inner.invars)
            return self.run(inner, [const_array(c) for c in consts], ins[-n:] if len(ins) > n else ins)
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
        run = lambda br: self.run(br.jaxpr, [const_array(c) for c in br.consts], operands)
        if is_const(index):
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
        n_consts, n_carry = scan_layout(params, ins, closed.jaxpr)
        consts, carry, xs = ins[:n_consts], ins[n_consts:n_consts + n_carry], ins[n_consts + n_carry:]
        body_consts = [const_array(c) for c in closed.consts]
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
        ys0 = [filled(s, np.zeros((), a.dtype)[()]) for s, a in zip(ys_shapes, ys_avals)]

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


def live_vars(jaxpr) -> set:
    """The variables of jaxpr that its outputs depend on (through its top-level equations)."""
    live = {v for v in jaxpr.outvars if not isinstance(v, Literal)}
    for eqn in reversed(jaxpr.eqns):
        if any(v in live for v in eqn.outvars):
            live.update(v for v in eqn.invars if not isinstance(v, Literal))
    return live
