"""Matrix products at full precision.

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
