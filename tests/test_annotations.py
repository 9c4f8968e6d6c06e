"""The public signatures' annotations (jaxtyping shapes among them) resolve: what a type checker reads."""

import inspect
import typing

import jax
import jaxtyping
import pytest

import jaxleg
import jaxleg.plotting
from jaxleg import _types

LAYERS = {"": jaxleg, **{f"{name}.": getattr(jaxleg, name) for name in (
    "identification", "kernels", "mjx", "montecarlo", "robot", "scenarios", "study", "tuning")}}
PUBLIC = [(prefix + name, getattr(layer, name)) for prefix, layer in LAYERS.items() for name in layer.__all__
          if callable(getattr(layer, name)) and not hasattr(_types, name)]
PUBLIC += [(f"plotting.{name}", getattr(jaxleg.plotting, name)) for name in dir(jaxleg.plotting)
           if not name.startswith("_") and inspect.isfunction(getattr(jaxleg.plotting, name))
           and getattr(jaxleg.plotting, name).__module__ == "jaxleg.plotting"]


@pytest.mark.parametrize("name, obj", PUBLIC, ids=[name for name, _ in PUBLIC])
def test_annotations_resolve(name, obj):
    target = obj.__init__ if inspect.isclass(obj) and "__init__" in vars(obj) else obj
    typing.get_type_hints(getattr(target, "__wrapped__", target))  # raises on a name that does not import


def test_array_arguments_carry_their_shapes():
    hints = typing.get_type_hints(jaxleg.inverse_dynamics)
    assert hints["q"] is hints["return"] is jaxleg.types.Joints
    types = jaxleg.types
    assert (types.Joints.dim_str, types.MassMatrix.dim_str, types.Theta.dim_str) == ("4", "4 4", "n")
    assert issubclass(jaxleg.types.Joints, jaxtyping.AbstractArray)
    assert typing.get_type_hints(jaxleg.mass_matrix)["return"] is jaxleg.types.MassMatrix
    assert typing.get_type_hints(jaxleg.rollout.__wrapped__)["key"] is jaxleg.types.Key
    key = jaxleg.types.Key
    assert isinstance(jax.random.key(0), key) and not isinstance(jax.numpy.zeros(4), key)
    assert isinstance(jax.numpy.zeros(4), jaxleg.types.Joints) and not isinstance(jax.numpy.zeros(3), jaxleg.types.Joints)


def test_the_namespace_is_in_layers_each_name_as_its_module_calls_it():
    assert len(jaxleg.__all__) <= 120
    for prefix, layer in {**LAYERS, "types.": jaxleg.types}.items():
        for name in layer.__all__:
            obj = getattr(layer, name)
            obj = getattr(obj, "__wrapped__", obj)  # a jitted function's own
            if str(getattr(obj, "__module__", "")).startswith("jaxleg"):  # a function or class of jaxleg
                assert obj.__name__ == name, prefix + name
    assert not set(jaxleg.__all__) & set(jaxleg.montecarlo.__all__) & set(jaxleg.tuning.__all__)
