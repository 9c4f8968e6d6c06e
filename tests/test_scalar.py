"""_scalar.materialize: each value computed once on a CPU, a level of a recursion one kernel, the values unchanged."""

import re

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg import _scalar


def _level(x):
    """Three values of one shape, one of another and a Python number, as a recursion's level has them."""
    return _scalar.materialize(((jnp.sin(x), jnp.cos(x)), (x * 2, jnp.stack([x, x**2, x**3]), 3.0)))


def _reductions(text: str) -> list[str]:
    """The compiled program's kernels that reduce (materialize's), by name."""
    entry = text[text.index("ENTRY"):]
    return re.findall(r"%(\S*reduce\S*) = .* fusion\(", entry)


def test_a_level_is_one_kernel_a_shape_and_its_values_are_the_inputs():
    x = jnp.linspace(0.1, 1.0, 64)
    batched = jax.jit(jax.vmap(_level))
    kernels = _reductions(batched.lower(x).compile().as_text())
    assert len(kernels) == 2, kernels  # the three scalars' shape, the stacked 3-vector's
    (sin, cos), (twice, powers, number) = batched(x)
    np.testing.assert_array_equal(sin, jnp.sin(x))
    np.testing.assert_array_equal(cos, jnp.cos(x))
    np.testing.assert_array_equal(twice, 2 * x)
    np.testing.assert_array_equal(powers, jnp.stack([x, x**2, x**3], axis=1))
    np.testing.assert_array_equal(number, 3.0)  # a constant passed through (vmap broadcasts it)


def test_a_materialized_level_differentiates_as_the_identity_both_ways():
    total = lambda x: sum(jnp.sum(v) for v in jax.tree.leaves(_level(x)) if not _scalar.is_number(v))
    plain = lambda x: jnp.sin(x) + jnp.cos(x) + 2 * x + x + x**2 + x**3
    for x in (0.3, 1.7):
        for derivative in (jax.grad, jax.jacfwd, jax.hessian):  # the same to the order of the sum's rounding
            np.testing.assert_allclose(derivative(total)(x), derivative(plain)(x), rtol=1e-14)
