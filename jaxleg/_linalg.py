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


def cholesky_solve(m: jax.Array, b: jax.Array):
    """Solve m x = b for a small symmetric positive definite (n, n) m by a Cholesky written out.

    b is (n,) or (n, k). Scalar arithmetic only (no LAPACK call, no matrix
    product): it fuses under vmap on any backend and runs in the Pallas kernels.
    Returns (x, the smallest pivot L_ii^2); a matrix that is not positive
    definite gives NaN.
    """
    n = m.shape[-1]
    low = [[None] * n for _ in range(n)]
    for j in range(n):
        d = m[j, j] - sum(low[j][k] ** 2 for k in range(j))
        low[j][j] = jnp.sqrt(d)
        for i in range(j + 1, n):
            low[i][j] = (m[i, j] - sum(low[i][k] * low[j][k] for k in range(j))) / low[j][j]
    y = [None] * n
    for i in range(n):
        y[i] = (b[i] - sum(low[i][k] * y[k] for k in range(i))) / low[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(low[k][i] * x[k] for k in range(i + 1, n))) / low[i][i]
    pivot = low[0][0] ** 2
    for i in range(1, n):
        pivot = jnp.minimum(pivot, low[i][i] ** 2)
    return jnp.stack(x), pivot
