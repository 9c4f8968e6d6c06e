"""The interpreter's structural primitives on object arrays of leg vectors: shapes, pointwise gathers, iota,
reductions and products (through the evaluator, ``ev``), each ``op(ev, ins, params, out_avals) -> outs``."""

from __future__ import annotations

import numpy as np


def is_const(x) -> bool:
    return isinstance(x, np.generic)


def filled(shape, value) -> np.ndarray:
    """An object array of shape holding value everywhere (np.full would turn numpy scalars into Python ones)."""
    out = np.empty(shape, object)
    for idx in np.ndindex(shape):
        out[idx] = value
    return out


def const_array(value) -> np.ndarray:
    """A concrete array as an object array of numpy scalars."""
    value = np.asarray(value)
    out = np.empty(value.shape, object)
    for idx in np.ndindex(value.shape):
        out[idx] = value[idx]
    return out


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
    out = filled(avals[0].shape, value[()])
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
    return [const_array(values)]


def _platform_index(ev, ins, params, avals):
    # The kernel runs on an accelerator that no branch names specially: take the default branch.
    platforms = params["platforms"]
    default = next((i for i, p in enumerate(platforms) if p is None), len(platforms) - 1)
    return [const_array(np.asarray(default, np.int32))]


OPS = {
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
