"""What defines a Monte Carlo result: the loop, which legs, when a leg counts as converged, how the work is cut."""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np

from jaxleg import _identifiable, _perturb
from jaxleg._errors import ConfigError
from jaxleg._groups import flat_fields, replace_grouped
from jaxleg._loop_config import LoopConfig, LoopSettings

KERNELS = ("auto", "xla", "pallas")
ERROR_STRIDE = 10  # control steps between the stored samples of the error history (0.1 s at 100 Hz)
DEFAULT_HOLD_S = 1.0  # a converged leg's error stays below tol for at least the run's last second


class Population(NamedTuple):
    """Which legs: ``legs`` perturbed copies of the nominal leg, drawn from ``seed`` (see jaxleg.perturb)."""

    legs: int
    spread: float  # CoM-distance spread
    seed: int = 0
    mass_spread: float = 0.0
    inertia_spread: float = 0.0
    distribution: str = "uniform"


class Convergence(NamedTuple):
    """When a leg counts as converged: its well-determined error stays below tol over at least the run's last hold
    steps; a direction is well determined when its singular value is at least cutoff times the largest."""

    tol: float  # relative error on the well-determined directions
    # control steps (DEFAULT_HOLD_S at the default control rate)
    hold: int = int(round(DEFAULT_HOLD_S / LoopConfig._field_defaults["control_dt"]))
    cutoff: float = _identifiable.DEFAULT_CUTOFF


class Execution(NamedTuple):
    """How the work is cut and run, apart from what is computed; pinned all the same: chunk and time_chunk decide
    the files a resume reads, and in float32 block and kernel move the last bits (rounding per program)."""

    chunk: int  # legs per chunk
    time_chunk: int = 0  # control steps per time chunk, a multiple of ERROR_STRIDE; 0: the whole run
    block: int = 0  # legs per vectorised block; 0: chunk / device count (fix it for equal results anywhere)
    kernel: str = "auto"  # "xla": the rollout vmapped; "pallas": each control step a few Pallas kernels (GPU);
    # "auto": "pallas" where it applies, else "xla" (kernel_choice)
    unroll: bool = False  # the vmapped loop's RK4 stages written out (see rollout): the same numbers


_FLAT = flat_fields({"population": Population, "convergence": Convergence, "execution": Execution})


class MonteCarloConfig(NamedTuple):
    """Everything that defines a Monte Carlo result (stored in DIR/config.json with the settings).

    Build it with ``MonteCarloConfig.make(loop, legs=..., spread=..., tol=..., chunk=..., ...)``
    from single fields, or from its groups.
    """

    loop: LoopConfig
    population: Population
    convergence: Convergence
    execution: Execution
    scenario: str = "custom"  # the preset the values came from (jaxleg.scenarios.SCENARIOS), printed with every number

    @classmethod
    def make(cls, loop: LoopConfig, *, legs: int, spread: float, tol: float, chunk: int,
             scenario: str = "custom", **fields) -> "MonteCarloConfig":
        """The configuration from single fields: Population's, Convergence's and Execution's by their names."""
        config = cls(loop, Population(legs, spread), Convergence(tol), Execution(chunk), scenario)
        return config.replace(**fields)

    def replace(self, **overrides) -> "MonteCarloConfig":
        """This configuration with whole groups or single fields (legs=, tol=, block=, ...) replaced."""
        return replace_grouped(self, _FLAT, overrides)

    def validate(self) -> "MonteCarloConfig":
        """Raise ValueError naming the first bad field; return self."""
        self.loop.validate()
        pop, conv, run = self.population, self.convergence, self.execution
        integer = lambda value: isinstance(value, int) and not isinstance(value, bool)
        for field, value in (("legs", pop.legs), ("chunk", run.chunk)):
            if not (integer(value) and value >= 1):
                raise ConfigError(f"MonteCarloConfig.{field}", f"{value!r}; expected an integer >= 1")
        if not (integer(run.time_chunk) and run.time_chunk >= 0 and run.time_chunk % ERROR_STRIDE == 0):
            raise ConfigError("MonteCarloConfig.time_chunk", f"{run.time_chunk!r}; expected 0 or a multiple of "
                              f"{ERROR_STRIDE} control steps ({ERROR_STRIDE * self.loop.control_dt:g} s)")
        if not (integer(run.block) and run.block >= 0 and (run.block == 0 or run.chunk % run.block == 0)):
            raise ConfigError("MonteCarloConfig.block",
                              f"{run.block!r}; expected 0 or a divisor of chunk = {run.chunk}")
        if not (integer(conv.hold) and 0 <= conv.hold <= self.loop.n_steps):
            raise ConfigError("MonteCarloConfig.hold", f"{conv.hold!r} control steps; expected an integer in "
                              f"[0, {self.loop.n_steps}] (the run's length: no leg could converge otherwise)")
        if not (integer(pop.seed) and 0 <= pop.seed < 2**63):
            raise ConfigError("MonteCarloConfig.seed", f"{pop.seed!r}; expected an integer >= 0")
        for field in ("spread", "mass_spread", "inertia_spread"):
            value = getattr(pop, field)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise ConfigError(f"MonteCarloConfig.{field}", f"{value!r}; expected a finite fraction >= 0")
        if not (isinstance(conv.tol, (int, float)) and np.isfinite(conv.tol) and conv.tol > 0):
            raise ConfigError("MonteCarloConfig.tol", f"{conv.tol!r}; expected a finite value > 0")
        if not (isinstance(conv.cutoff, (int, float)) and 0.0 < conv.cutoff < 1.0):
            raise ConfigError("MonteCarloConfig.cutoff", f"{conv.cutoff!r}; expected a fraction of the largest "
                              "singular value in (0, 1)")
        if run.kernel not in KERNELS:
            raise ConfigError("MonteCarloConfig.kernel", f"{run.kernel!r}; expected one of {KERNELS}")
        if run.kernel == "pallas" and self.loop.plant != "jax":
            raise ConfigError("MonteCarloConfig.kernel", f"'pallas' with loop.plant = {self.loop.plant!r}; "
                              "expected the 'jax' plant (the kernel evaluates jaxleg's own dynamics)")
        if not isinstance(run.unroll, bool):
            raise ConfigError("MonteCarloConfig.unroll", f"{run.unroll!r}; expected True or False")
        if pop.distribution not in _perturb.DISTRIBUTIONS:
            raise ConfigError("MonteCarloConfig.distribution", f"{pop.distribution!r}; "
                              f"expected one of {_perturb.DISTRIBUTIONS}")
        return self

    def to_json(self) -> dict:
        as_dict = lambda value: value._asdict() if hasattr(value, "_asdict") else value
        return {field: as_dict(value) for field, value in self._asdict().items()}

    def block_on(self, devices: int) -> int:
        """The legs per device of each program: ``block``, or where 0 the chunk (or all the legs, if fewer)
        split over the devices."""
        return self.execution.block or -(-min(self.execution.chunk, self.population.legs) // devices)

    @property
    def truth(self) -> str:
        """"exact" when the parametrisation can represent every leg, else "best 5-parameter fit"."""
        pop = self.population
        surrogate = self.loop.params == "com" and (pop.mass_spread > 0 or pop.inertia_spread > 0)
        return "best 5-parameter fit" if surrogate else "exact"


def as_json(tree) -> dict:
    """{path: value as float64 lists} of a pytree's leaves: exact, as config.json and the summary store them."""
    leaves = jax.tree_util.tree_leaves_with_path(tree)
    return {jax.tree_util.keystr(path).lstrip("."): np.asarray(x, np.float64).tolist() for path, x in leaves}


def settings_json(settings: LoopSettings) -> dict:
    return as_json(settings)
