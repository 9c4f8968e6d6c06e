"""The leg's physical parameters: a validated pytree of arrays."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

# Field name -> shape of one leg. Every field is an array leaf; a batch of legs
# carries the same leading axes on every field.
_FIELD_SHAPES: dict[str, tuple[int, ...]] = {
    "upper_length": (),
    "lower_length": (),
    "mass": (2,),
    "com": (2, 3),
    "inertia": (2, 3, 3),
    "gravity": (3,),
}
_FIELDS = tuple(_FIELD_SHAPES)
_DEFAULT_GRAVITY = (0.0, 0.0, -9.81)
# Relative slack for the symmetry, definiteness and triangle checks: a tensor
# built in float32 must still pass.
_INERTIA_RTOL = 1e-6


def _is_concrete(value: Any) -> bool:
    return not isinstance(value, jax.core.Tracer)


def _solid_cylinder_inertia(mass: float, length: float, radius: float) -> np.ndarray:
    """Inertia about the CoM of a solid cylinder along z, kg m^2."""
    lateral = mass * (3.0 * radius**2 + length**2) / 12.0
    return np.diag([lateral, lateral, 0.5 * mass * radius**2])


@jax.tree_util.register_pytree_with_keys_class
class LegParams:
    """Physical parameters of the 4-DoF leg (SI units).

    Attributes:
      upper_length: () m, hip to knee along link 1's +z axis.
      lower_length: () m, knee to tip along link 2's +z axis.
      mass: (2,) kg, upper and lower link.
      com: (2, 3) m, each link's centre of mass in its own link frame (link 1's
        frame sits at the hip, link 2's at the knee).
      inertia: (2, 3, 3) kg m^2, each link's inertia about its centre of mass,
        in its link frame.
      gravity: (3,) m/s^2 in the world frame.

    A batch of legs is one ``LegParams`` whose fields share leading axes, so
    ``jax.jit``, ``jax.vmap`` and ``jax.grad`` pass straight through it.
    Construction from concrete values checks shapes, signs, finiteness and that
    each inertia is symmetric positive definite and obeys the triangle
    inequality, raising ``ValueError`` naming the field; construction with
    traced values (inside jit/vmap) checks nothing.
    """

    __slots__ = _FIELDS

    upper_length: jax.Array
    lower_length: jax.Array
    mass: jax.Array
    com: jax.Array
    inertia: jax.Array
    gravity: jax.Array

    def __init__(self, *, upper_length, lower_length, mass, com, inertia,
                 gravity=_DEFAULT_GRAVITY):
        values = dict(upper_length=upper_length, lower_length=lower_length,
                      mass=mass, com=com, inertia=inertia, gravity=gravity)
        if all(_is_concrete(v) for v in values.values()):
            with jax.ensure_compile_time_eval():  # inside jit, jnp.asarray of a constant would be traced
                values = {k: _as_float(k, v) for k, v in values.items()}
            _validate({k: np.asarray(v) for k, v in values.items()})  # as stored: 1e300 is inf in float32
        for name, value in values.items():
            object.__setattr__(self, name, jnp.asarray(value))

    def __setattr__(self, name, value):
        raise AttributeError("LegParams is immutable; use p.replace(...)")

    @classmethod
    def default(cls) -> "LegParams":
        """A nominal human-sized robot leg.

        ========  ======  ======  =================  ==========================
        link      length  mass    CoM (link frame)   inertia about CoM
        ========  ======  ======  =================  ==========================
        upper     0.40 m  3.0 kg  (0, 0, 0.20) m     solid cylinder, r = 5 cm
        lower     0.40 m  1.5 kg  (0, 0, 0.18) m     solid cylinder, r = 3.5 cm
        ========  ======  ======  =================  ==========================

        Gravity is (0, 0, -9.81) m/s^2, so at q = 0 the leg points straight up.
        """
        return cls(
            upper_length=0.40,
            lower_length=0.40,
            mass=np.array([3.0, 1.5]),
            com=np.array([[0.0, 0.0, 0.20], [0.0, 0.0, 0.18]]),
            inertia=np.stack([_solid_cylinder_inertia(3.0, 0.40, 0.05),
                              _solid_cylinder_inertia(1.5, 0.40, 0.035)]),
        )

    def replace(self, **fields) -> "LegParams":
        """A copy with the given fields replaced (validated like construction)."""
        unknown = set(fields) - set(_FIELDS)
        if unknown:
            raise ValueError(f"LegParams has no field(s) {sorted(unknown)}; "
                             f"expected some of {list(_FIELDS)}")
        return LegParams(**{**self._asdict(), **fields})

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Leading axes shared by every field; () for a single leg."""
        return tuple(jnp.shape(self.upper_length))

    def _asdict(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in _FIELDS}

    def tree_flatten(self):
        return tuple(getattr(self, name) for name in _FIELDS), None

    def tree_flatten_with_keys(self):
        return tuple((jax.tree_util.GetAttrKey(name), getattr(self, name)) for name in _FIELDS), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        del aux
        obj = object.__new__(cls)  # no validation: leaves may be tracers or None
        for name, child in zip(_FIELDS, children):
            object.__setattr__(obj, name, child)
        return obj

    def __repr__(self):
        body = ", ".join(f"{k}={np.asarray(v).tolist()!r}" if _is_concrete(v) else f"{k}={v}"
                         for k, v in self._asdict().items())
        return f"LegParams({body})"


def replace_unchecked(p: LegParams, **fields) -> LegParams:
    """``p.replace(**fields)`` without validation, for values built inside transforms."""
    leaves = {**p._asdict(), **fields}
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(p), [leaves[k] for k in _FIELDS])


def _as_float(name: str, value) -> jax.Array:
    """A concrete field as the array it is stored as: integers and bools become JAX's default float."""
    try:
        array = jnp.asarray(value)
    except (TypeError, ValueError, OverflowError) as error:
        raise ValueError(f"LegParams.{name} = {value!r} is not an array of numbers ({error})") from None
    if jnp.issubdtype(array.dtype, jnp.integer) or array.dtype == jnp.bool_:
        array = array.astype(jnp.result_type(float))
    return array


def _batch_shape(values: dict[str, np.ndarray]) -> tuple:
    """The batch shape most fields agree on (each field's shape less its own trailing shape)."""
    prefixes = []
    for name, value in values.items():
        own = _FIELD_SHAPES[name]
        if value.ndim >= len(own) and value.shape[value.ndim - len(own):] == own:
            prefixes.append(value.shape[:value.ndim - len(own)])
    return max(prefixes, key=prefixes.count) if prefixes else ()


def _first_bad(name: str, value: np.ndarray, bad: np.ndarray, batch: tuple, unit: str = "") -> str:
    """'LegParams.name[i] = v' for the first leg of a batch where bad holds (the whole field for one leg)."""
    if not batch:
        return f"LegParams.{name} = {value.tolist()}{unit}"
    index = _first(bad.reshape(batch + (-1,)).any(axis=-1))
    label = ", ".join(map(str, index))
    return f"LegParams.{name}[{label}] = {value[index].tolist()}{unit} (leg {label} of a batch of shape {batch})"


def _first(bad: np.ndarray) -> tuple:
    return tuple(int(i) for i in np.argwhere(bad)[0])


def _floats(x) -> str:
    x = np.asarray(x)
    return f"{x:.6g}" if x.ndim == 0 else "[" + ", ".join(map(_floats, x)) + "]"


def _bad_link(inertia: np.ndarray, bad: np.ndarray, batch: tuple) -> str:
    """'LegParams.inertia[i, link] = tensor kg m^2 (...)' for the first link where bad (batch + (2,)) holds."""
    index = _first(bad)
    where = f"link {index[-1]}" + (f" of leg {', '.join(map(str, index[:-1]))} of a batch of shape {batch}"
                                   if batch else "")
    return f"LegParams.inertia[{', '.join(map(str, index))}] = {_floats(inertia[index])} kg m^2 ({where})"


def _validate(values: dict[str, np.ndarray]) -> None:
    batch = _batch_shape(values)
    for name, value in values.items():
        expected = batch + _FIELD_SHAPES[name]
        if value.shape != expected:
            raise ValueError(f"LegParams.{name} has shape {value.shape}; expected "
                             f"{expected} (batch shape {batch} + {_FIELD_SHAPES[name]})")
        if value.dtype not in (np.float32, np.float64):
            raise ValueError(f"LegParams.{name} has dtype {value.dtype}; expected float32 or float64 (the dynamics "
                             "and the estimators need at least float32's precision)")
        if value.dtype != values["mass"].dtype:
            raise ValueError(f"LegParams.{name} has dtype {value.dtype}, mass {values['mass'].dtype}; expected one "
                             "dtype for every field")
        bound = np.sqrt(np.finfo(value.dtype).max)  # squares and products of the parameters stay finite
        finite = np.isfinite(value) & (np.abs(value) <= bound)
        if not np.all(finite):
            raise ValueError(f"{_first_bad(name, value, ~finite, batch)} is not finite or beyond +-{float(bound):.3g} "
                             f"({value.dtype}: its squares must be finite)")
    for name in ("upper_length", "lower_length", "mass"):
        positive = values[name] > 0
        if not np.all(positive):
            unit = "m" if "length" in name else "kg"
            raise ValueError(f"{_first_bad(name, values[name], ~positive, batch)}; expected > 0 {unit} "
                             f"(and representable in {values[name].dtype})")
    value = values["inertia"].astype(np.float64)
    scale = np.abs(value).max(axis=(-1, -2), keepdims=True)  # per link
    unit = value / np.where(scale > 0, scale, 1.0)  # scaled to 1: no overflow in the eigenvalues near float max
    bad = np.any(np.abs(unit - np.swapaxes(unit, -1, -2)) > _INERTIA_RTOL, axis=(-1, -2))
    if np.any(bad):
        raise ValueError(f"{_bad_link(value, bad, batch)} is not symmetric")
    eig = np.linalg.eigvalsh(0.5 * (unit + np.swapaxes(unit, -1, -2)))

    def moments(bad):  # of the first bad link, in kg m^2
        index = _first(bad)
        return _floats(eig[index] * scale[index][0])

    bad = np.any(eig <= _INERTIA_RTOL, axis=-1)
    if np.any(bad):
        raise ValueError(f"{_bad_link(value, bad, batch)} has principal moments {moments(bad)}; expected a "
                         "positive definite tensor")
    bad = np.any(eig.sum(axis=-1, keepdims=True) - 2.0 * eig < -_INERTIA_RTOL, axis=-1)
    if np.any(bad):
        raise ValueError(f"{_bad_link(value, bad, batch)} has principal moments {moments(bad)}; expected each "
                         "to be at most the sum of the other two (triangle inequality)")
