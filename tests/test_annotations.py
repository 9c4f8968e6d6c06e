"""The public signatures' annotations (jaxtyping shapes among them) resolve: what a type checker reads."""

import inspect
import typing

import jax
import jaxtyping
import pytest

import jaxleg
import jaxleg.plotting
from jaxleg import _types

PUBLIC = [(name, getattr(jaxleg, name)) for name in jaxleg.__all__
          if callable(getattr(jaxleg, name)) and not hasattr(_types, name)]
PUBLIC += [(f"plotting.{name}", getattr(jaxleg.plotting, name)) for name in dir(jaxleg.plotting)
           if not name.startswith("_") and inspect.isfunction(getattr(jaxleg.plotting, name))
           and getattr(jaxleg.plotting, name).__module__ == "jaxleg.plotting"]


@pytest.mark.parametrize("name, obj", PUBLIC, ids=[name for name, _ in PUBLIC])
def test_annotations_resolve(name, obj):
    target = obj.__init__ if inspect.isclass(obj) and "__init__" in vars(obj) else obj
    typing.get_type_hints(getattr(target, "__wrapped__", target))  # raises on a name that does not import


def test_array_arguments_carry_their_shapes():
    hints = typing.get_type_hints(jaxleg.inverse_dynamics)
    assert hints["q"] is hints["return"] is jaxleg.Joints
    assert (jaxleg.Joints.dim_str, jaxleg.MassMatrix.dim_str, jaxleg.Theta.dim_str) == ("4", "4 4", "n")
    assert issubclass(jaxleg.Joints, jaxtyping.AbstractArray)
    assert typing.get_type_hints(jaxleg.mass_matrix)["return"] is jaxleg.MassMatrix
    assert typing.get_type_hints(jaxleg.rollout.__wrapped__)["key"] is jaxleg.Key
    key = jaxleg.Key
    assert isinstance(jax.random.key(0), key) and not isinstance(jax.numpy.zeros(4), key)
    assert isinstance(jax.numpy.zeros(4), jaxleg.Joints) and not isinstance(jax.numpy.zeros(3), jaxleg.Joints)
