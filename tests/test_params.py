import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxleg
from helpers import random_leg


def _fields(**overrides):
    p = jaxleg.LegParams.default()
    fields = {k: np.asarray(getattr(p, k)) for k in
              ("upper_length", "lower_length", "mass", "com", "inertia", "gravity")}
    fields.update(overrides)
    return fields


@pytest.mark.parametrize("field, value, message", [
    ("upper_length", 0.0, "expected > 0"),
    ("lower_length", -0.3, "expected > 0"),
    ("mass", np.array([3.0, 0.0]), "expected > 0"),
    ("mass", np.array([3.0, 1.0, 1.0]), "expected (2,)"),
    ("com", np.zeros((2, 2)), "expected (2, 3)"),
    ("gravity", np.array([0.0, np.nan, -9.81]), "not finite"),
    ("inertia", np.stack([np.diag([1.0, 1.0, 1.0]), np.diag([1.0, 1.0, -1e-3])]), "positive definite"),
    ("inertia", np.stack([np.diag([1.0, 1.0, 1.0]), np.diag([0.1, 0.1, 1.0])]), "triangle"),
    ("inertia", np.stack([np.eye(3), np.eye(3) + np.triu(np.ones((3, 3)), 1) * 0.1]), "symmetric"),
])
def test_bad_params_raise_value_error_naming_the_field(field, value, message):
    with pytest.raises(ValueError, match=rf"LegParams\.{field}.*{message}" if "expected (" not in message
                       else rf"LegParams\.{field}"):
        jaxleg.LegParams(**_fields(**{field: value}))


def test_replace_validates_and_rejects_unknown_fields():
    p = jaxleg.LegParams.default()
    assert float(p.replace(upper_length=0.5).upper_length) == 0.5
    with pytest.raises(ValueError, match="upper_length"):
        p.replace(upper_length=-1.0)
    with pytest.raises(ValueError, match="no field"):
        p.replace(lenght=1.0)


def test_is_a_pytree_of_arrays_that_batches():
    legs = [random_leg(s) for s in range(3)]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *legs)
    assert batch.batch_shape == (3,)
    assert all(isinstance(leaf, jax.Array) for leaf in jax.tree.leaves(batch))
    # a concrete batch validates too
    jaxleg.LegParams(**{k: getattr(batch, k) for k in
                        ("upper_length", "lower_length", "mass", "com", "inertia", "gravity")})
    masses = jax.vmap(lambda p: p.mass.sum())(batch)
    np.testing.assert_allclose(masses, [np.sum(leg.mass) for leg in legs])


def test_traced_construction_does_not_check():
    # a negative length inside jit is not checked (the caller validated outside)
    @jax.jit
    def build(length):
        return jaxleg.LegParams.default().replace(upper_length=length).upper_length
    assert float(build(-1.0)) == -1.0


def test_default_leg_is_physical_and_documented():
    p = jaxleg.LegParams.default()
    assert p.batch_shape == ()
    assert float(p.upper_length) == 0.40 and float(p.mass[0]) == 3.0
    assert "solid cylinder" in jaxleg.LegParams.default.__doc__
