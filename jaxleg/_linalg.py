"""Matrix products at full precision, and small solves in plain arithmetic.

On NVIDIA GPUs a float32 ``dot_general`` at JAX's default precision runs on the
tensor cores in TF32 (a 10-bit mantissa, about 1e-3 relative), whatever the
algorithm around it needs. Every matrix product in jaxleg goes through these
helpers, which ask for ``Precision.HIGHEST``: true float32 on GPUs, and the same
numbers as before on CPUs (where HIGHEST is the default anyway). A test walks the
loop's, the truth's and the statistics' jaxprs and fails on any other product.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

HIGHEST = jax.lax.Precision.HIGHEST


def matmul(a, b):
    """``a @ b`` at ``Precision.HIGHEST``."""
    return jnp.matmul(a, b, precision=HIGHEST)


def dot(a, b):
    """``jnp.dot(a, b)`` at ``Precision.HIGHEST``."""
    return jnp.dot(a, b, precision=HIGHEST)


def einsum(subscripts: str, *operands):
    """``jnp.einsum`` at ``Precision.HIGHEST``."""
    return jnp.einsum(subscripts, *operands, precision=HIGHEST)


def cholesky_solve(m, b: jax.Array, stage=None):
    """Solve m x = b for a small symmetric positive definite (n, n) m by a Cholesky written out.

    m is an (n, n) array or n rows of n scalars; b is (n,) or (n, k). Scalar arithmetic only (no LAPACK call, no
    matrix product): it fuses under vmap on any backend and runs in the Pallas kernels. ``stage``, if given, is
    applied to each column of the factor and each step of the substitutions (``_scalar.materialize``: computed
    once on a CPU). Returns (x, the smallest pivot: L_jj^2, m_jj less the squares before it); a matrix that is not
    positive definite gives NaN.
    """
    rows = isinstance(m, (list, tuple))
    n = len(m) if rows else m.shape[-1]
    entry = (lambda i, j: m[i][j]) if rows else (lambda i, j: m[i, j])
    stage = stage or (lambda x: x)
    low, inv, pivots = [[None] * n for _ in range(n)], [None] * n, [None] * n  # inv[j] = 1 / L_jj

    def minus(x, terms):
        for t in terms:
            x = x - t
        return x
    for j in range(n):
        pivots[j] = minus(entry(j, j), (low[j][k] ** 2 for k in range(j)))
        low[j][j] = jnp.sqrt(pivots[j])
        inv[j] = 1 / low[j][j]
        for i in range(j + 1, n):
            low[i][j] = minus(entry(i, j), (low[i][k] * low[j][k] for k in range(j))) * inv[j]
        column = stage([inv[j]] + [low[i][j] for i in range(j + 1, n)])
        inv[j] = column[0]
        for i in range(j + 1, n):
            low[i][j] = column[i - j]
    y = [None] * n
    for i in range(n):
        y[i] = stage(minus(b[i], (low[i][k] * y[k] for k in range(i))) * inv[i])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = stage(minus(y[i], (low[k][i] * x[k] for k in range(i + 1, n))) * inv[i])
    pivot = pivots[0]
    for d in pivots[1:]:
        pivot = jnp.minimum(pivot, d)
    return jnp.stack(x), pivot
