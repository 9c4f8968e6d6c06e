"""The closed loop's static choices (``LoopConfig``) and its traced settings (``LoopSettings``), grouped by meaning."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxleg import _controllers, _estimators, _plant, _settings_check
from jaxleg._controllers import Gains
from jaxleg._defaults import CONTROL_DT
from jaxleg._dims import LEG
from jaxleg._errors import ConfigError
from jaxleg._groups import flat_fields, replace_grouped
from jaxleg._measurement import ACCELERATIONS
from jaxleg._plant import PlantEffects

PLANTS = ("jax", "mjx")


class LoopConfig(NamedTuple):
    """Static choices of a closed-loop run (hashable: a change recompiles)."""

    params: str = "com"  # "com" (the paper's 5), "inertial" (the 20) or "base" (the 16 identifiable combinations)
    controller: str = "ctc"  # see jaxleg.CONTROLLERS
    estimator: str = "rls-sqrt"  # see jaxleg.ESTIMATORS
    accel: str = "true"  # "true" plant acceleration, "difference" of velocities, "filtered" regressor
    integrator: str = "rk4"  # "rk4" or "euler" (semi-implicit)
    control_dt: float = CONTROL_DT  # s, the zero-order-hold period
    substeps: int = 10  # plant steps per control period (1 kHz by default)
    n_steps: int = 1000  # control steps (10 s by default)
    hold_compensation: bool = True  # "ctc" evaluated at the middle of each hold (see jaxleg.ctc)
    plant: str = "jax"  # "jax" (forward_dynamics_ne integrated here) or "mjx" (MuJoCo MJX steps)
    friction_columns: bool = False  # estimate viscous, Coulomb and offset torques per joint too (FRICTION_COLUMNS)

    def validate(self) -> "LoopConfig":
        """Raise ValueError naming the first bad field; return self."""
        choices = dict(params=_controllers.PARAMETRISATIONS, controller=_controllers.CONTROLLERS,
                       estimator=_estimators.ESTIMATORS, accel=ACCELERATIONS, integrator=_plant.INTEGRATORS,
                       plant=PLANTS)
        for field, allowed in choices.items():
            if getattr(self, field) not in allowed:
                raise ConfigError(f"LoopConfig.{field}", f"{getattr(self, field)!r}; expected one of {allowed}")
        tracking = _estimators.TRACKING_ESTIMATORS
        if (self.controller == "slotine-li") != (self.estimator in tracking):
            raise ConfigError("LoopConfig.estimator", f"{self.estimator!r} with controller = {self.controller!r}; "
                              f"expected the controller 'slotine-li' with an estimator of {tracking}, and only then")
        if self.estimator == "rls-physical" and self.params != "inertial":
            raise ConfigError("LoopConfig.estimator", f"'rls-physical' with params = {self.params!r}; expected params "
                              "'inertial' (it estimates the 20 inertial parameters in log-Cholesky coordinates)")
        if not self.control_dt > 0:
            raise ConfigError("LoopConfig.control_dt", f"{self.control_dt!r}; expected > 0 s")
        for field in ("friction_columns", "hold_compensation"):
            if not isinstance(getattr(self, field), bool):
                raise ConfigError(f"LoopConfig.{field}", f"{getattr(self, field)!r}; expected True or False")
        if self.friction_columns and self.estimator == "slotine-li":
            raise ConfigError("LoopConfig.friction_columns", "True with estimator = 'slotine-li'; expected an "
                              "estimator of regression pairs or 'composite' (the columns enter the torque prediction)")
        for field in ("substeps", "n_steps"):
            if not (isinstance(getattr(self, field), int) and getattr(self, field) >= 1):
                raise ConfigError(f"LoopConfig.{field}", f"{getattr(self, field)!r}; expected an integer >= 1")
        return self

    @property
    def plant_dt(self) -> float:
        return self.control_dt / self.substeps


class EstimatorSettings(NamedTuple):
    """The estimator's hyperparameters (each estimator reads those it has; see jaxleg.ESTIMATORS)."""

    forgetting: jax.Array  # () lambda in (0, 1]
    noise_weight: jax.Array  # () r > 0
    p0: jax.Array  # () initial covariance scale
    max_trace: jax.Array  # () cap on trace(P); inf for none


class SensorSettings(NamedTuple):
    """What the measurement adds: noise on the measured state, the "filtered" mode's low-pass."""

    q_noise: jax.Array  # () rad, std of the position measurement noise
    qd_noise: jax.Array  # () rad/s, std of the velocity measurement noise
    filter_bandwidth: jax.Array  # () rad/s, the "filtered" mode's low-pass a/(s + a)


class ScenarioSettings(NamedTuple):
    """What happens to the leg during the run."""

    payload_mass: jax.Array  # () kg, a point mass grasped at the tip ...
    payload_time: jax.Array  # () s ... from this time on (inf: never)


_FLAT = flat_fields({"estimator": EstimatorSettings, "sensor": SensorSettings, "scenario": ScenarioSettings})


class LoopSettings(NamedTuple):
    """Traced settings of a closed-loop run, grouped by meaning: new values reuse the compiled program."""

    gains: Gains
    estimator: EstimatorSettings
    sensor: SensorSettings
    scenario: ScenarioSettings
    effects: PlantEffects  # damping, friction, armature, torque-sensor bias: the plant's alone
    speed_limit: jax.Array  # () rad/s; a joint faster than this marks the leg diverged

    @classmethod
    def default(cls, dtype=None, joints: int = LEG.joints, **overrides) -> "LoopSettings":
        """No forgetting, r = 1, p0 = 1, no cap, no noise, a = 20 rad/s, no payload, no effects, 50 rad/s.

        Per-joint settings (joints,): 4 for the leg, ``robot.nv`` for another robot. overrides as in
        ``replace``, scalars taken in dtype.
        """
        f = lambda x: jnp.asarray(x, dtype)
        settings = cls(Gains.default(dtype, joints), EstimatorSettings(f(1.0), f(1.0), f(1.0), f(jnp.inf)),
                       SensorSettings(f(0.0), f(0.0), f(20.0)), ScenarioSettings(f(0.0), f(jnp.inf)),
                       PlantEffects.none(dtype, joints), f(50.0))
        return settings.replace(**{k: v if k in cls._fields and k != "speed_limit" else _number(k, v, dtype)
                                   for k, v in overrides.items()})

    def replace(self, **overrides) -> "LoopSettings":
        """These settings with some replaced: whole groups (gains=, estimator=, sensor=, scenario=, effects=,
        speed_limit=) or single fields by their own names (p0=, forgetting=, q_noise=, payload_mass=, ...).
        A Python number takes the dtype of the value it replaces. Concrete values are checked (ConfigError
        naming the field: its dtype, shape and range, see ``_settings_check``)."""
        converted = {k: v if k in self._fields and k != "speed_limit" else _number(k, v, self._field_dtype(k))
                     for k, v in overrides.items()}
        return _settings_check.check_settings(replace_grouped(self, _FLAT, converted))

    def _field_dtype(self, name: str):
        if name == "speed_limit":
            return self.speed_limit.dtype
        return getattr(getattr(self, _FLAT[name]), name).dtype if name in _FLAT else None


def _number(name: str, value, dtype) -> jax.Array:
    """value as an array of dtype, or ConfigError naming the setting (``LoopSettings.estimator.p0``) where it is
    not numbers."""
    if isinstance(value, jax.Array):
        return value
    try:
        if isinstance(value, (str, bytes)) or value is None:
            raise TypeError(type(value).__name__)
        return jnp.asarray(value, dtype)
    except (TypeError, ValueError, OverflowError) as error:
        path = f"{_FLAT[name]}.{name}" if name in _FLAT else name
        raise ConfigError(f"LoopSettings.{path}", f"{value!r}; expected a number ({error})") from None
