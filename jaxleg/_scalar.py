"""Arithmetic on tuples of scalars, for dynamics written out: a 3-vector is three scalars, a 3 x 3 matrix three
rows of them.

Under ``vmap`` each scalar becomes a vector over legs, so the whole computation is elementwise and XLA fuses it
into a few kernels (on a GPU one per batch, in the Pallas kernels none at all). A component may be a Python
number: a structural constant (a fixed frame's quarter-turn axes, the bias torque's zero acceleration, a unit
column of the regressor), which the helpers fold, so a zero or a one costs no operation.
"""

from __future__ import annotations

import contextlib
import contextvars

import jax
import jax.numpy as jnp

_KERNEL_TRACE = contextvars.ContextVar("jaxleg_kernel_trace", default=False)


def is_number(x) -> bool:
    return isinstance(x, (int, float))


def snap(x) -> float:
    """A model constant as a Python float, exactly 0 or +-1 within 1e-12 of them (cos(pi/2) is 6e-17): a
    structural zero or one then costs no operation."""
    x = float(x)
    for exact in (0.0, 1.0, -1.0):
        if abs(x - exact) < 1e-12:
            return exact
    return x


def mul(a, b):
    if is_number(a) and not is_number(b):
        a, b = b, a
    if is_number(b) and b in (0, 1):
        return 0 if b == 0 else a
    return a * b


def add_all(*terms):
    """The sum of scalars, zeros skipped."""
    terms = [t for t in terms if not (is_number(t) and t == 0)]
    total = terms[0] if terms else 0
    for t in terms[1:]:
        total = total + t
    return total


def sub(a, b):
    if is_number(b) and b == 0:
        return a
    return -b if is_number(a) and a == 0 else a - b


def add(*vs):
    """The sum of vectors (tuples of equal length)."""
    return tuple(add_all(*c) for c in zip(*vs))


def scale(v, s):
    return tuple(mul(c, s) for c in v)


def dot(a, b):
    return add_all(*(mul(x, y) for x, y in zip(a, b)))


def cross(a, b):
    return (sub(mul(a[1], b[2]), mul(a[2], b[1])), sub(mul(a[2], b[0]), mul(a[0], b[2])),
            sub(mul(a[0], b[1]), mul(a[1], b[0])))


def sym_apply(s, v):
    """S v for a symmetric 3 x 3 S given as (xx, xy, yy, xz, yz, zz)."""
    xx, xy, yy, xz, yz, zz = s
    return (dot((xx, xy, xz), v), dot((xy, yy, yz), v), dot((xz, yz, zz), v))


def apply(r, v):
    """R v, R three rows."""
    return tuple(dot(row, v) for row in r)


def apply_t(r, v):
    """R^T v."""
    return tuple(dot(col, v) for col in zip(*r))


def matmul(a, b):
    """A B of two 3 x 3 matrices as rows."""
    cols = tuple(zip(*b))
    return tuple(tuple(dot(row, col) for col in cols) for row in a)


def as_array(x, dtype):
    """A scalar, a Python number as a 0-d array of dtype."""
    return jnp.asarray(x, dtype) if is_number(x) else x


def sin_cos(q):
    """(sin q, cos q), computed once.

    On CPU, XLA would fuse (and so recompute) the sines and cosines into each of the
    dozens of kernels that read them, unvectorised: forward dynamics ran 3.9x slower.
    The optimisation barrier keeps them one vectorised kernel there; GPUs fuse freely.
    """
    def once(q):
        return jax.lax.optimization_barrier((jnp.sin(q), jnp.cos(q)))
    return jax.lax.platform_dependent(q, cpu=once, default=lambda q: (jnp.sin(q), jnp.cos(q)))


def _computed_once(*values) -> list:
    return [jnp.sum(jnp.stack([v, jnp.zeros_like(v)]), axis=0) for v in values]


def materialize(tree):
    """tree with each array leaf computed once, where XLA on a CPU would recompute it in every kernel that reads
    it: it fuses an elementwise producer into each of its consumers, so a tree's recursion, written out, is
    recomputed from its inputs for every output (6x the Panda's mass matrix; ``optimization_barrier`` does not stop
    it there). A sum with a stacked zero is a reduction, which XLA keeps as a kernel of its own: the same values.
    Other platforms pass them through."""
    leaves, treedef = jax.tree.flatten(tree)
    where = [i for i, x in enumerate(leaves) if not is_number(x)]
    if not where:
        return tree
    done = cpu_or_default(_computed_once, lambda *v: list(v), *(leaves[i] for i in where))
    for i, x in zip(where, done):
        leaves[i] = x
    return jax.tree.unflatten(treedef, leaves)


@contextlib.contextmanager
def kernel_trace():
    """While the Pallas kernels trace a function (``_kernel._leg_map``): ``cpu_or_default`` takes the default."""
    token = _KERNEL_TRACE.set(True)
    try:
        yield
    finally:
        _KERNEL_TRACE.reset(token)


def cpu_or_default(cpu, default, *args):
    """``jax.lax.platform_dependent(*args, cpu=cpu, default=default)``, and the default alone while the kernels
    trace: they run on an accelerator, and a cond there would keep all its operands live in a kernel."""
    if _KERNEL_TRACE.get():
        return default(*args)
    return jax.lax.platform_dependent(*args, cpu=cpu, default=default)
