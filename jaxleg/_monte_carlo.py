"""Monte Carlo over perturbed legs: the rollout vmapped and sharded, in resumable chunks.

The legs are cut into chunks of ``chunk`` legs and the run into chunks of
``time_chunk`` control steps. Each piece runs as one jitted program: the legs
of a chunk are split into blocks of ``block`` legs, the blocks sharded over all
``jax.devices()`` (``shard_map``) and each block vmapped, so every leg is
computed by the same program whatever the number of devices: results are bit
for bit those of one device. One exception, measured with jax 0.10.2: in float32
on a CPU with ``compiler_options()`` (XLA's older fusion emitters), one device and
several agree only to float32's rounding, which the adaptive loop grows to about
1e-5 in the final relative errors. XLA compiles a one-device program unpartitioned,
and those emitters then make slightly different code. Any two counts above one
still agree bit for bit, as do all counts in float64 or with XLA's default options.

After each piece the loop's state and the statistics so far are written to
``DIR`` atomically (``_folder``: one writer at a time, every file checked before
any work); a rerun with the same folder and configuration resumes from there,
so an interruption loses at most the piece in flight. ``DIR/config.json`` pins
everything that defines the result (the configuration, the loop settings, the
nominal leg, the reference's values, the versions): a folder written under
others is refused, naming what differs.

The statistics are over all legs. A leg converges at the first control step
from which its relative error stays below ``tol`` to the end, and only if it
stays below for at least the last ``hold`` steps; a leg that never does, or that
diverged, counts as never converged (+inf) in every percentile, and a
percentile that falls on such a leg is reported as null.
"""

from __future__ import annotations

import contextlib
import math
import time
import warnings
from pathlib import Path
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg import (_closed_loop, _controllers, _distributed, _folder, _identifiable, _inertia, _kernel, _linalg,
                    _perturb, _step, _version, _xla)
from jaxleg._loop_config import LoopConfig, LoopSettings
from jaxleg._defaults import PALLAS_BLOCK
from jaxleg._errors import ConfigError
from jaxleg._groups import flat_fields, replace_grouped
from jaxleg._io import write_atomic
from jaxleg._params import LegParams

KERNELS = ("auto", "xla", "pallas")
ERROR_STRIDE = 10  # control steps between the stored samples of the error history (0.1 s at 100 Hz)
TRACKING_WINDOW_S = 2.0  # tracking RMS over the run's last 2 s
DEFAULT_HOLD_S = 1.0  # a converged leg's error stays below tol for at least the run's last second
Z95 = 1.959963984540054  # the standard normal's 97.5 % point


class LegStats(NamedTuple):
    """Per-leg statistics of one rollout (leading axis: legs).

    "Well determined": on the directions the reference excites well (``jaxleg.well_determined``);
    "all directions": on every combination the torques identify at all (the structural projector).
    """

    rel_error: jax.Array  # (K / ERROR_STRIDE,) relative error on all identifiable directions, every 0.1 s
    well_determined_error: jax.Array  # (K / ERROR_STRIDE,) relative error on the well-determined directions
    final_error_per_param: jax.Array  # (n,) |theta_hat - theta| / |theta| per parameter at the end
    initial_rel_error: jax.Array  # () at t = 0 (the nominal leg's estimate), all directions
    initial_well_determined_error: jax.Array  # () at t = 0, well-determined directions
    final_rel_error: jax.Array  # () all directions
    final_well_determined_error: jax.Array  # ()
    period_mean_error: jax.Array  # () the well-determined error averaged over the run's last excitation period
    convergence_time: jax.Array  # () s, well determined; inf if not below tol over the last hold steps, or diverged
    convergence_time_all_directions: jax.Array  # () s, the same rule on all identifiable directions
    tracking_rms: jax.Array  # () rad over the last 2 s
    nonphysical_fraction: jax.Array  # () of the control steps whose estimate was not a physical leg
    theta_hat: jax.Array  # (n [+ FRICTION_COLUMNS],) the final estimate
    theta_true: jax.Array  # (n [+ FRICTION_COLUMNS],) the plant's parameters in the same parametrisation
    first_moment: jax.Array  # (2,) kg m, the final estimate's identifiable first moments (``first_moments``)
    true_first_moment: jax.Array  # (2,) kg m, the plant's
    com_distance: jax.Array  # (2,) m, the final estimate's first moments m_i c_i,z over the nominal masses
    true_com_distance: jax.Array  # (2,) m, the plant's
    mass_true: jax.Array  # (2,) kg, the plant's link masses
    com_floor: jax.Array  # (2,) m, |Lc_i (m_i / m_i,nom - 1)|: the CoM error of an exact first moment over m_i,nom
    diverged: jax.Array  # () bool


class _Partial(NamedTuple):
    """Per-leg statistics of the steps run so far, what a time chunk adds to."""

    rel_error: jax.Array  # (k / ERROR_STRIDE,) the error history so far, all directions
    well_determined_error: jax.Array  # (k / ERROR_STRIDE,)
    initial_rel_error: jax.Array  # () the error at the run's first step
    initial_well_determined_error: jax.Array  # ()
    last_above: jax.Array  # () int32, the last step whose well-determined error was >= tol (-1: none yet)
    last_above_all: jax.Array  # () int32, the same for all directions
    tracking_sq: jax.Array  # () rad^2, sum of squared tracking errors inside the final window
    period_sum: jax.Array  # () sum of the well-determined error over the run's last excitation period
    final_error_per_param: jax.Array  # (n,) as of the last step run
    final_rel_error: jax.Array  # ()
    final_well_determined_error: jax.Array  # ()
    nonphysical_steps: jax.Array  # () int32, steps so far whose estimate was not a physical leg
    theta_hat: jax.Array  # (n [+ FRICTION_COLUMNS],) after the last step run
    theta_true: jax.Array  # (n [+ FRICTION_COLUMNS],)
    first_moment: jax.Array  # (2,) kg m
    true_first_moment: jax.Array  # (2,) kg m
    com_distance: jax.Array  # (2,) m
    true_com_distance: jax.Array  # (2,) m
    mass_true: jax.Array  # (2,) kg
    com_floor: jax.Array  # (2,) m
    diverged: jax.Array  # () bool


class Criteria(NamedTuple):
    """How a leg's estimate is judged, traced (a new tolerance or cutoff reuses the compiled programs)."""

    tol: jax.Array  # () relative error below which a leg counts as converged
    rows: jax.Array  # (n, n) the well-determined directions as rows, the others zero (``WellDetermined``)
    period_steps: jax.Array  # () int32, control steps of one excitation period (``period_mean_error``)


def criteria(config: "MonteCarloConfig", well: _identifiable.WellDetermined, dtype) -> Criteria:
    """The ``Criteria`` of config's tolerance and the well-determined directions ``well``, in dtype."""
    rows = well.weights()[:, None] * well.directions
    steps = max(1, int(round(well.period_s / config.loop.control_dt)))
    return Criteria(jnp.asarray(config.tol, dtype), jnp.asarray(rows, dtype), jnp.asarray(steps, jnp.int32))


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
    scenario: str = "custom"  # the preset the values came from (jaxleg.SCENARIOS), printed with every number

    @classmethod
    def make(cls, loop: LoopConfig, *, legs: int, spread: float, tol: float, chunk: int,
             scenario: str = "custom", **fields) -> "MonteCarloConfig":
        """The configuration from single fields: Population's, Convergence's and Execution's by their names."""
        config = cls(loop, Population(legs, spread), Convergence(tol), Execution(chunk), scenario)
        return config.replace(**fields)

    def replace(self, **overrides) -> "MonteCarloConfig":
        """This configuration with whole groups or single fields (legs=, tol=, block=, ...) replaced."""
        return replace_grouped(self, _FLAT, overrides)

    def __getattr__(self, name):  # single fields read through their group: config.legs, config.tol, ...
        if name in _FLAT:
            return getattr(getattr(self, _FLAT[name]), name)
        raise AttributeError(f"'MonteCarloConfig' object has no attribute {name!r}")

    def validate(self) -> "MonteCarloConfig":
        """Raise ValueError naming the first bad field; return self."""
        self.loop.validate()
        for field in ("legs", "chunk"):
            value = getattr(self, field)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise ConfigError(f"MonteCarloConfig.{field}", f"{value!r}; expected an integer >= 1")
        if not (isinstance(self.time_chunk, int) and self.time_chunk >= 0 and self.time_chunk % ERROR_STRIDE == 0):
            raise ConfigError("MonteCarloConfig.time_chunk", f"{self.time_chunk!r}; expected 0 or a multiple of "
                              f"{ERROR_STRIDE} control steps ({ERROR_STRIDE * self.loop.control_dt:g} s)")
        if not (isinstance(self.block, int) and self.block >= 0 and (self.block == 0 or self.chunk % self.block == 0)):
            raise ConfigError("MonteCarloConfig.block",
                              f"{self.block!r}; expected 0 or a divisor of chunk = {self.chunk}")
        if not (isinstance(self.hold, int) and 0 <= self.hold <= self.loop.n_steps):
            raise ConfigError("MonteCarloConfig.hold", f"{self.hold!r} control steps; expected an integer in "
                              f"[0, {self.loop.n_steps}] (the run's length: no leg could converge otherwise)")
        if not (isinstance(self.seed, int) and not isinstance(self.seed, bool) and 0 <= self.seed < 2**63):
            raise ConfigError("MonteCarloConfig.seed", f"{self.seed!r}; expected an integer >= 0")
        for field in ("spread", "mass_spread", "inertia_spread"):
            value = getattr(self, field)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise ConfigError(f"MonteCarloConfig.{field}", f"{value!r}; expected a finite fraction >= 0")
        if not (isinstance(self.tol, (int, float)) and np.isfinite(self.tol) and self.tol > 0):
            raise ConfigError("MonteCarloConfig.tol", f"{self.tol!r}; expected a finite value > 0")
        if not (isinstance(self.cutoff, (int, float)) and 0.0 < self.cutoff < 1.0):
            raise ConfigError("MonteCarloConfig.cutoff", f"{self.cutoff!r}; expected a fraction of the largest "
                              "singular value in (0, 1)")
        if self.kernel not in KERNELS:
            raise ConfigError("MonteCarloConfig.kernel", f"{self.kernel!r}; expected one of {KERNELS}")
        if self.kernel == "pallas" and self.loop.plant != "jax":
            raise ConfigError("MonteCarloConfig.kernel", f"'pallas' with loop.plant = {self.loop.plant!r}; "
                              "expected the 'jax' plant (the kernel evaluates jaxleg's own dynamics)")
        if not isinstance(self.unroll, bool):
            raise ConfigError("MonteCarloConfig.unroll", f"{self.unroll!r}; expected True or False")
        if self.distribution not in _perturb.DISTRIBUTIONS:
            raise ConfigError("MonteCarloConfig.distribution", f"{self.distribution!r}; "
                              f"expected one of {_perturb.DISTRIBUTIONS}")
        return self

    def to_json(self) -> dict:
        as_dict = lambda value: value._asdict() if hasattr(value, "_asdict") else value
        return {field: as_dict(value) for field, value in self._asdict().items()}

    def block_on(self, devices: int) -> int:
        """The legs per device of each program: ``block``, or where 0 the chunk (or all the legs, if fewer)
        split over the devices."""
        return self.block or -(-min(self.chunk, self.legs) // devices)

    @property
    def truth(self) -> str:
        """"exact" when the parametrisation can represent every leg, else "best 5-parameter fit"."""
        surrogate = self.loop.params == "com" and (self.mass_spread > 0 or self.inertia_spread > 0)
        return "best 5-parameter fit" if surrogate else "exact"


def _window(total_steps: int, control_dt: float) -> int:
    return min(total_steps, int(round(TRACKING_WINDOW_S / control_dt)))


class Readout(NamedTuple):
    """What a leg's statistics read off its plant and its estimates (``readout``)."""

    estimate: Callable  # theta_hat (n [+ extra],) -> (first moments (2,) kg m, CoM distances (2,) m)
    truth: Callable  # p_true (one leg) -> (first moments, CoM distances, masses (2,) kg, CoM floor (2,) m)


def readout(params: str, p_nom: LegParams) -> Readout:
    """The first moments and CoM distances of parametrisation params' estimates and of a plant, on nominal p_nom.

    The CoM distance of an estimate is its first moment m_i c_i,z over the nominal mass m_i,nom (for "com"
    exactly the paper's theta_b Lc1_nom and theta_d Lc2_nom): no torque tells a link's mass on its own.
    """
    model = _controllers.make_model(params, p_nom)
    n = model.basis.shape[1]

    def estimate(theta):
        pi = _linalg.matmul(model.basis, theta[:n])
        return _controllers.first_moments(p_nom, pi), _controllers.com_distances(params, p_nom, theta)

    def truth(p):
        lc = p.com[..., 2]
        return (_controllers.first_moments(p, _inertia.inertial_parameters(p)), lc, p.mass,
                jnp.abs(lc * (p.mass - p_nom.mass) / p_nom.mass))
    return Readout(estimate, truth)


def _segment_stats(log: _step.Log, k0, total_steps: int, judge: Criteria, control_dt: float,
                   read: Readout, p_true: LegParams) -> _Partial:
    """The statistics of one leg's Log of steps k0, k0 + 1, ... of a run of total_steps (p_true: its plant)."""
    k = k0 + jnp.arange(log.rel_error.shape[0])
    n = judge.rows.shape[0]
    well = _identifiable.well_determined_error(judge.rows, log.theta_hat[:, :n], log.theta_true[:, :n])
    last = lambda error: jnp.max(jnp.where(~(error < judge.tol), k, -1)).astype(jnp.int32)
    in_window = (k >= total_steps - _window(total_steps, control_dt))[:, None]
    in_period = k >= total_steps - jnp.minimum(judge.period_steps, total_steps)
    theta, theta_hat = log.theta_true[-1], log.theta_hat[-1]
    per_param = jnp.abs(theta_hat - theta) / jnp.maximum(jnp.abs(theta), jnp.finfo(theta.dtype).tiny)
    first, com = read.estimate(theta_hat)
    true_first, true_com, mass, floor = read.truth(p_true)
    return _Partial(log.rel_error[::ERROR_STRIDE], well[::ERROR_STRIDE], log.rel_error[0], well[0], last(well),
                    last(log.rel_error), jnp.sum(jnp.where(in_window, (log.q - log.q_ref) ** 2, 0.0)),
                    jnp.sum(jnp.where(in_period, well, 0.0)), per_param, log.rel_error[-1], well[-1],
                    jnp.sum(~log.physical).astype(jnp.int32), theta_hat, theta, first, true_first, com, true_com,
                    mass, floor, log.diverged[-1])


def _join(before: _Partial | None, after: _Partial) -> _Partial:
    """The statistics of two consecutive pieces of a run (host arrays, legs leading)."""
    if before is None:
        return after
    history = lambda field: np.concatenate([getattr(before, field), getattr(after, field)], axis=-1)
    return after._replace(rel_error=history("rel_error"), well_determined_error=history("well_determined_error"),
                          initial_rel_error=before.initial_rel_error,
                          initial_well_determined_error=before.initial_well_determined_error,
                          last_above=np.maximum(before.last_above, after.last_above),
                          last_above_all=np.maximum(before.last_above_all, after.last_above_all),
                          tracking_sq=before.tracking_sq + after.tracking_sq,
                          period_sum=before.period_sum + after.period_sum,
                          nonphysical_steps=before.nonphysical_steps + after.nonphysical_steps)


def _finish(part: _Partial, total_steps: int, control_dt: float, hold: int, period_steps: int) -> LegStats:
    """LegStats of a whole run from its accumulated statistics (numpy or jax arrays)."""
    xp = jnp if isinstance(part.final_rel_error, jax.Array) else np
    dtype = part.final_rel_error.dtype

    def convergence(last_above):
        start = last_above + 1  # the first step from which the error stays below tol
        ok = (total_steps - start >= max(hold, 1)) & ~part.diverged
        return xp.where(ok, start * control_dt, xp.inf).astype(dtype)
    rms = xp.sqrt(part.tracking_sq / (4 * _window(total_steps, control_dt)))
    nonphysical = (part.nonphysical_steps / total_steps).astype(dtype)
    period_mean = (part.period_sum / min(period_steps, total_steps)).astype(dtype)
    return LegStats(part.rel_error, part.well_determined_error, part.final_error_per_param, part.initial_rel_error,
                    part.initial_well_determined_error, part.final_rel_error, part.final_well_determined_error,
                    period_mean, convergence(part.last_above), convergence(part.last_above_all), rms, nonphysical,
                    part.theta_hat, part.theta_true, part.first_moment, part.true_first_moment, part.com_distance,
                    part.true_com_distance, part.mass_true, part.com_floor, part.diverged)


def leg_stats(log: _step.Log, p_true: LegParams, p_nom: LegParams, config: MonteCarloConfig,
              well: _identifiable.WellDetermined) -> LegStats:
    """Statistics of one leg's whole Log (its plant p_true, the controller's p_nom), as the Monte Carlo takes them.

    ``well``: the run's well-determined directions (``jaxleg.well_determined``).
    """
    total, loop = log.rel_error.shape[0], config.loop
    judge = criteria(config, well, log.theta_hat.dtype)
    part = _segment_stats(log, 0, total, judge, loop.control_dt, readout(loop.params, p_nom), p_true)
    return _finish(part, total, loop.control_dt, config.hold, int(judge.period_steps))


class _Shared(NamedTuple):
    """What every leg of a run shares: traced arguments of the programs, replicated on every device."""

    setup: _step.Setup  # built once per run (make_setup): the model, the truth, the nominal estimate
    reference: object
    settings: LoopSettings
    judge: Criteria  # the tolerance and the well-determined directions


def _shared(loop: LoopConfig, p_nom: LegParams, reference, settings: LoopSettings, judge: Criteria) -> _Shared:
    """The run's shared values, its Setup computed once (one compiled program, not op by op)."""
    return _Shared(jax.jit(_step.make_setup, static_argnums=0)(loop, p_nom), reference, settings, judge)


class _Programs(NamedTuple):
    init: Callable  # (shared, legs, keys) -> LoopState, for devices x block legs
    segment: Callable  # (n) -> jitted (shared, k0, legs, keys, state) -> (state, _Partial) over n control steps
    sharding: jax.sharding.NamedSharding  # the legs axis over all devices


_PROGRAMS: dict = {}  # programs that take the shared values as arguments, by everything static they depend on
_COMPILED: dict = {}  # their executables, by program, name and argument signature


def _programs(config: MonteCarloConfig, shared: _Shared, mjx_model) -> tuple[_Programs, tuple | None]:
    """The per-round programs (each device vmaps its own block of legs), and the key they are cached by.

    Every device runs the program of one block, whatever the device count, so a leg's
    numbers do not depend on how many devices share the work. The vmapped programs take
    the shared values as arguments, so runs that differ only in settings, reference
    coefficients or nominal leg reuse one compiled program; the Pallas kernels fold them
    in as constants, and the MJX plant's template is folded in too, so those are built per run.
    """
    loop = config.loop
    key = None if (config.kernel == "pallas" or loop.plant == "mjx") else (
        loop, config.hold, config.unroll, tuple(jax.devices()), jax.tree.structure(shared))
    if key is not None and key in _PROGRAMS:
        return _PROGRAMS[key], key
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("legs",))
    legs_spec, shared_spec = jax.sharding.PartitionSpec("legs"), jax.sharding.PartitionSpec()
    fixed = shared  # the Pallas kernels' constants

    def init_leg(sh, p_true, key):
        return _closed_loop.initial_state(loop, p_true, sh.setup, sh.reference, sh.settings, key)

    def segment_kernel(n, sh, k0, p_true, key, state):  # the kernels fold in the shared values; sh.judge is traced
        state, log = _kernel.rollout_legs(loop._replace(n_steps=n), p_true, fixed.setup, fixed.reference,
                                          fixed.settings, state, k0, keys=key,
                                          block=min(PALLAS_BLOCK, p_true.mass.shape[0]),
                                          interpret=jax.devices()[0].platform == "cpu")
        read = readout(loop.params, fixed.setup.model.p_nom)
        stats = lambda lg, p: _segment_stats(lg, k0, loop.n_steps, sh.judge, loop.control_dt, read, p)
        return state, jax.vmap(stats)(log, p_true)

    def segment_leg(n, sh, k0, p_true, key, state):
        state, log = _closed_loop.rollout_segment(loop._replace(n_steps=n), p_true, sh.setup, sh.reference,
                                                  sh.settings, key, state, k0, mjx_model, unroll=config.unroll)
        return state, _segment_stats(log, k0, loop.n_steps, sh.judge, loop.control_dt,
                                     readout(loop.params, sh.setup.model.p_nom), p_true)

    def on_devices(fn, specs):
        # check_vma off: MJX's step loops carry fields (qacc_warmstart) that start device-invariant
        in_axes = tuple(None if s == shared_spec else 0 for s in specs)
        return _xla.jit(jax.shard_map(jax.vmap(fn, in_axes=in_axes), mesh=mesh, in_specs=specs,
                                      out_specs=legs_spec, check_vma=False))

    segments = {}

    def segment(n):
        if n not in segments:
            specs = (shared_spec, shared_spec) + (legs_spec,) * 3
            if config.kernel == "pallas":
                segments[n] = _xla.jit(jax.shard_map(lambda sh, k0, *leg: segment_kernel(n, sh, k0, *leg), mesh=mesh,
                                                     in_specs=specs, out_specs=legs_spec, check_vma=False))
            else:
                segments[n] = on_devices(lambda sh, k0, *leg: segment_leg(n, sh, k0, *leg), specs)
        return segments[n]
    programs = _Programs(on_devices(init_leg, (shared_spec,) + (legs_spec,) * 2), segment,
                         jax.sharding.NamedSharding(mesh, legs_spec))
    if key is not None:
        _PROGRAMS[key] = programs
    return programs, key


def _pallas_fits(block: int) -> bool:
    return block % PALLAS_BLOCK == 0 or block & (block - 1) == 0


def kernel_choice(config: MonteCarloConfig, p_nom: LegParams, reference, settings: LoopSettings,
                  devices: int | None = None) -> tuple[str, str]:
    """The kernel a ``kernel="auto"`` configuration runs on ``devices`` (default all), and why.

    ("pallas", "") on a GPU for a float32 run of the JAX plant whose block (see
    ``MonteCarloConfig.block_on``) suits the kernels and whose kernels trace on this
    JAX; otherwise ("xla", the first reason it does not apply). A configuration
    naming its kernel gets that one and "".
    """
    if config.kernel != "auto":
        return config.kernel, ""
    platform = jax.default_backend()
    block = config.block_on(devices or jax.device_count())
    if platform != "gpu":
        return "xla", f"the Pallas kernels run on GPUs, this is {platform}"
    if config.loop.plant != "jax":
        return "xla", f"loop.plant = {config.loop.plant!r}: the kernels evaluate jaxleg's own plant"
    if p_nom.mass.dtype != jnp.float32:
        return "xla", f"{p_nom.mass.dtype}: the kernels are measured in float32 only"
    if not _pallas_fits(block):
        return "xla", f"{block} legs per device: the kernels need a multiple of {PALLAS_BLOCK} or a power of 2"
    reason = _kernel_failure(config, p_nom, reference, settings)
    return ("xla", reason) if reason else ("pallas", "")


def _kernel_failure(config: MonteCarloConfig, p_nom: LegParams, reference, settings: LoopSettings) -> str | None:
    """Why the kernels cannot trace on this (untested) JAX, or None (``_kernel.fallback_reason``)."""
    loop = config.loop._replace(n_steps=1)

    def trace():  # one leg, one control step: what the kernels need of this JAX
        leg = _perturb.perturb(jax.random.key(config.seed), p_nom, 1)
        state = jax.vmap(lambda p: _closed_loop.initial_state(loop, p, p_nom, reference, settings,
                                                              jax.random.key(0)))(leg)
        return _kernel.rollout_legs(loop, leg, p_nom, reference, settings, state, 0, keys=jax.random.split(
            jax.random.key(0), 1), block=1, interpret=True)
    return _kernel.fallback_reason(lambda: jax.eval_shape(trace))


def _kernel_or_fallback(config: MonteCarloConfig, p_nom: LegParams, reference, settings: LoopSettings
                        ) -> MonteCarloConfig:
    """config, or with kernel "xla" and a warning saying why, where the Pallas kernels cannot trace (untested JAX)."""
    reason = _kernel_failure(config, p_nom, reference, settings)
    if reason is None:
        return config
    warnings.warn(f"MonteCarloConfig.kernel = 'pallas' runs as 'xla' (the vmapped loop): {reason}", RuntimeWarning,
                  stacklevel=3)
    return config.replace(kernel="xla")


def _signature(args) -> tuple:
    leaves, treedef = jax.tree.flatten(args)
    return treedef, tuple((np.shape(x), str(getattr(x, "dtype", type(x))), getattr(x, "sharding", None)) for x in leaves)


def _as_json(tree) -> dict:
    leaves = jax.tree_util.tree_leaves_with_path(tree)
    return {jax.tree_util.keystr(path).lstrip("."): np.asarray(x, np.float64).tolist() for path, x in leaves}


def _settings_json(settings: LoopSettings) -> dict:
    return _as_json(settings)


def pinned(config: MonteCarloConfig, p_nom: LegParams, reference, settings: LoopSettings) -> dict:
    """What DIR/config.json holds: everything that defines the result, exact (floats as float64 values)."""
    import importlib.metadata as md
    versions = {"jaxleg": _version.__version__, "jax": jax.__version__, "jaxlib": md.version("jaxlib")}
    if config.loop.plant == "mjx":
        versions["mujoco-mjx"] = md.version("mujoco-mjx")
    return {**config.to_json(), "dtype": np.dtype(p_nom.mass.dtype).name, "settings": _settings_json(settings),
            "p_nom": _as_json(p_nom), "reference": {"type": type(reference).__name__, **_as_json(reference)},
            "platform": jax.devices()[0].platform, "versions": versions}


IDENTIFIABILITY = "identifiability.npz"  # a finished run's WellDetermined, beside legs.npz


def read_well_determined(out: Path) -> _identifiable.WellDetermined:
    """The well-determined directions a finished run in folder out judged its legs by (its identifiability.npz)."""
    arrays = _folder.load_npz(Path(out) / IDENTIFIABILITY, {f: () for f in _identifiable.WellDetermined._fields})
    return _identifiable.WellDetermined(
        arrays["singular_values"], arrays["directions"], float(arrays["cutoff"]), arrays["well_determined"],
        float(arrays["period_s"]))


def _piece_path(out: Path, i: int, j: int) -> Path:
    return out / f"piece_{i:05d}_{j:03d}.npz"


def _chunk_path(out: Path, i: int) -> Path:
    return out / f"chunk_{i:05d}.npz"


def read_stats(out: Path, n_chunks: int) -> LegStats:
    """The per-leg statistics of a finished run in folder out (its n_chunks chunk files), legs in order.

    Each chunk file is read whole and closed before the next is opened.
    """
    chunks = [_folder.load_npz(_chunk_path(Path(out), i), {k: () for k in LegStats._fields}) for i in range(n_chunks)]
    return LegStats(**{k: np.concatenate([c[k] for c in chunks]) for k in LegStats._fields})


class _Layout(NamedTuple):
    """How a run is cut: legs into chunks, each chunk into rounds of `width` legs, time into pieces."""

    n_chunks: int
    width: int  # legs per round: one block on each device
    times: list  # (k0, n) of each time chunk

    def legs(self, config: MonteCarloConfig, i: int) -> tuple[int, int]:
        return i * config.chunk, min(config.legs, (i + 1) * config.chunk)

    def rounds(self, config: MonteCarloConfig, i: int) -> int:
        lo, hi = self.legs(config, i)
        return -(-(hi - lo) // self.width)


def _check_results(out: Path, config: MonteCarloConfig, layout: _Layout, n_hist: int, n_state: int, stamp: str
                   ) -> dict:
    """Read every existing piece and chunk file (FolderError naming a damaged one, or one of another configuration
    than ``stamp``); {chunk: time chunks done}. A piece holds each leg's state, so any device layout resumes it."""
    done = {}
    for i in range(layout.n_chunks):
        lo, hi = layout.legs(config, i)
        size = hi - lo
        if _chunk_path(out, i).exists():
            fields = {k: (size,) for k in LegStats._fields}
            arrays = _folder.load_npz(_chunk_path(out, i), {**fields, "legs": (size,), "rel_error": (size, n_hist),
                                                            "well_determined_error": (size, n_hist), "config": ()})
            _folder.check_stamp(_chunk_path(out, i), arrays, stamp)
            if not np.array_equal(arrays["legs"], np.arange(lo, hi)):
                raise _folder.FolderError(f"{_chunk_path(out, i)} holds other legs than {lo}..{hi - 1}; delete it to "
                                          "recompute that chunk, or use another folder")
            done[i] = len(layout.times)
            continue
        pieces = [j for j in range(len(layout.times)) if _piece_path(out, i, j).exists()]
        if pieces:
            j = max(pieces)
            fields = {f"part_{f}": (size,) for f in _Partial._fields}
            fields.update({f"state_{n}": (size,) for n in range(n_state)}, config=())
            _folder.check_stamp(_piece_path(out, i, j), _folder.load_npz(_piece_path(out, i, j), fields), stamp)
            done[i] = j + 1
    return done


def _estimate_bytes(config: MonteCarloConfig, n_params: int, itemsize: int) -> int:
    """A lower bound on the memory a run needs at once: every leg's parameters and history, one piece's logs."""
    n_hist = -(-config.loop.n_steps // ERROR_STRIDE)
    per_leg = 31 + 2 * n_hist + 5 * n_params + 30  # parameters, two error histories, estimate, truth and state
    span = config.time_chunk or config.loop.n_steps
    per_step = 12 + 2 * n_params  # what one leg's Log keeps per control step for its statistics
    return itemsize * (config.legs * per_leg + min(config.chunk, config.legs) * span * per_step)


def available_bytes() -> int:
    """Memory a run can use: the device's on an accelerator, the host's physical memory on a CPU."""
    device = jax.devices()[0]
    if device.platform != "cpu":
        stats = device.memory_stats() or {}
        if "bytes_limit" in stats:
            return int(stats["bytes_limit"])
    import os
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def run_monte_carlo(config: MonteCarloConfig, p_nom: LegParams, reference, settings: LoopSettings,
                    out: Path, *, progress: bool = True, after_write: Callable[[int, int], None] | None = None,
                    finish: Callable[[LegStats, dict], None] | None = None):
    """Run (or resume) the Monte Carlo in folder ``out``; returns (LegStats of all legs, timing dict).

    Legs chunk i, time chunk j: its state and statistics so far go to
    ``out/piece_i_j.npz``, the last time chunk's final statistics to
    ``out/chunk_i.npz`` (and the pieces are removed), and when every chunk is
    done the per-leg table to ``out/legs.npz`` (see ``leg_table``).
    ``after_write(i, j)`` is called after each file is written (tests use it to
    interrupt a run). ``finish(stats, timing)`` is called by process 0 once legs.npz is
    written, with the folder still locked: what it writes there (the command's
    summary.json and plot) no second run can interleave with. Measurement noise is keyed
    per leg by (seed, leg index).
    The timing (compile_s, run_s, plant_steps) is the folder's total over all the
    runs that computed it, so a rerun of a finished folder reports the original; it
    also names the kernel and block that ran (what "auto" and block 0 resolved to).
    With ``kernel="pallas"`` on a JAX release outside ``jaxleg._kernel.TESTED_JAX``, the
    kernels are traced on one leg first; where that fails the run warns (RuntimeWarning,
    with the error) and runs the vmapped loop, pinned as ``kernel="xla"``.

    Raises ValueError (``FolderError``) naming the file and what to do when the
    folder is in use by another process, pinned to another configuration, or
    holds a damaged file; nothing is computed then.

    Across processes: after ``jax.distributed.initialize()`` (on CPUs with
    ``jax_cpu_collectives_implementation`` set to "gloo"), every process calls this
    with the same arguments and the same ``out`` (a shared folder). The legs mesh
    spans all processes' devices; process 0 writes the folder, every process gets
    the same LegStats. A process started with other arguments is refused on every
    process (ValueError naming the fields, before any work).
    """
    from tqdm.auto import tqdm

    config.validate()
    _closed_loop.check_inputs(p_nom, reference, settings)
    if config.kernel == "pallas":
        config = _kernel_or_fallback(config, p_nom, reference, settings)
    loop, devices = config.loop, jax.device_count()
    config = config.replace(kernel=kernel_choice(config, p_nom, reference, settings, devices)[0])
    block = config.block_on(devices)
    if config.kernel == "pallas" and not _pallas_fits(block):
        raise ConfigError("MonteCarloConfig.block", f"{block} legs per device with kernel 'pallas'; expected a "
                          f"multiple of {PALLAS_BLOCK} or a power of 2 (set chunk or block)")
    config = config.replace(block=block)  # the block used is part of the result (float32 rounds per program)
    dtype = p_nom.mass.dtype
    n_params = _controllers.nominal_theta(loop.params, p_nom).shape[0]
    need, have = _estimate_bytes(config, n_params, np.dtype(dtype).itemsize), available_bytes()
    if need > have:
        raise ConfigError("MonteCarloConfig.legs", f"{config.legs}: the run needs at least {need / 2**30:.3g} GiB at "
                          f"once, more than the {have / 2**30:.3g} GiB here; run fewer legs (or several folders)")
    out = Path(out)
    wanted = pinned(config, p_nom, reference, settings)
    span = config.time_chunk or loop.n_steps
    layout = _Layout(-(-config.legs // config.chunk), block * devices,
                     [(k0, min(span, loop.n_steps - k0)) for k0 in range(0, loop.n_steps, span)])
    n_hist = -(-loop.n_steps // ERROR_STRIDE)
    _distributed.check_runtime()
    _distributed.agree({**wanted, "out": str(out.resolve())}, "configuration", _folder.differences)
    lead = _distributed.lead()
    timing_path = out / _folder.TIMING
    with contextlib.ExitStack() as hold_folder:
        def open_folder() -> dict:
            """Lock the folder (process 0, for the whole run) and check its configuration, before any work."""
            hold_folder.enter_context(_folder.exclusive(out))
            _folder.remove_stale_temporaries(out)
            results = sorted(out.glob("piece_*.npz")) + sorted(out.glob("chunk_*.npz"))
            unpinned = _folder.check_config(out, wanted, results)
            timing = ({"compile_s": 0.0, "run_s": 0.0, "plant_steps": 0} if unpinned or not timing_path.exists()
                      else _folder.read_json(timing_path))
            return {"unpinned": unpinned, "timing": timing}
        opened = _distributed.from_lead(open_folder, (_folder.FolderError,))
        unpinned, timing = opened["unpinned"], opened["timing"]
        well = _identifiable.well_determined(loop, p_nom, reference, settings, config.cutoff)
        judge = criteria(config, well, dtype)
        shared = _shared(loop, p_nom, reference, settings, judge)
        mjx_model = _closed_loop.mjx_base_model(p_nom, loop) if loop.plant == "mjx" else None
        programs, cache_key = _programs(config, shared, mjx_model)
        legs_all = _perturb.perturb(jax.random.key(config.seed), p_nom, config.legs, com_spread=config.spread,
                                    mass_spread=config.mass_spread, inertia_spread=config.inertia_spread,
                                    distribution=config.distribution)
        noise_key = jax.random.fold_in(jax.random.key(config.seed), 1)
        put = lambda x: _distributed.put(x, programs.sharding)
        replicated = jax.sharding.NamedSharding(programs.sharding.mesh, jax.sharding.PartitionSpec())
        shared_dev = jax.tree.map(lambda x: _distributed.put(x, replicated), shared)
        leg_rows = lambda i: [np.minimum(np.arange(lo, lo + layout.rounds(config, i) * layout.width), hi - 1)
                              .reshape(-1, layout.width) for lo, hi in [layout.legs(config, i)]][0]  # padded: last leg
        round_args = lambda i: [(jax.tree.map(lambda x: put(x[r]), legs_all),
                                 put(jax.vmap(lambda n: jax.random.fold_in(noise_key, n))(jnp.asarray(r))))
                                for r in leg_rows(i)]
        first_legs, first_keys = round_args(0)[0]
        treedef = jax.tree.structure(jax.eval_shape(programs.init, shared_dev, first_legs, first_keys))
        stamp = _folder.stamp(wanted)
        check = lambda: {"done": list(_check_results(out, config, layout, n_hist, treedef.num_leaves, stamp).items())}
        done = dict(_distributed.from_lead(check, (_folder.FolderError,))["done"])  # every file read first
        bar = tqdm(total=layout.n_chunks * len(layout.times), initial=sum(done.values()),
                   desc="Monte Carlo pieces", disable=not (progress and lead))

        def call(name, fn, *args):
            """fn(*args), compiled on first use (every round has the same shapes), the executable kept."""
            slot = (cache_key, name, _signature(args)) if cache_key is not None else None
            executable = _COMPILED.get(slot) if slot is not None else None
            if executable is None:
                start = time.perf_counter()
                executable = fn.lower(*args).compile()
                timing["compile_s"] += time.perf_counter() - start
                if slot is not None:
                    _COMPILED[slot] = executable
                elif name not in local:
                    local[name] = executable
            return executable(*args)
        local = {}

        def write(path, **arrays):
            nonlocal unpinned
            if not lead:
                return
            if unpinned:  # the configuration is pinned with the first result, exclusively
                _folder.pin_config(out, wanted)
                unpinned = False
            write_atomic(path, lambda f: np.savez(f, **arrays))
            _folder.write_json(timing_path, timing)

        for i in range(layout.n_chunks):
            j0 = done.get(i, 0)
            if j0 == len(layout.times):
                continue
            lo, hi = layout.legs(config, i)
            size = hi - lo
            rounds = round_args(i)
            if j0 == 0:
                states, part = [call("init", programs.init, shared_dev, lg, k) for lg, k in rounds], None
            else:
                saved = _folder.load_npz(_piece_path(out, i, j0 - 1), {})
                states = [jax.tree.unflatten(treedef, [put(saved[f"state_{n}"][row - lo])  # each leg's, as padded
                                                       for n in range(treedef.num_leaves)])
                          for row in leg_rows(i)]
                part = _Partial(**{f: saved[f"part_{f}"] for f in _Partial._fields})
            for j in range(j0, len(layout.times)):
                k0, n = layout.times[j]
                start, compiling = time.perf_counter(), timing["compile_s"]
                results = [call(("segment", n), programs.segment(n), shared_dev, jnp.asarray(k0), lg, k, st)
                           for (lg, k), st in zip(rounds, states)]
                states = [r[0] for r in results]
                piece = jax.tree.map(lambda *x: np.concatenate([_distributed.host(v) for v in x])[:size],
                                     *[r[1] for r in results])
                timing["run_s"] += time.perf_counter() - start - (timing["compile_s"] - compiling)
                timing["plant_steps"] += size * n * loop.substeps
                part = _join(part, piece)
                if j + 1 < len(layout.times):
                    leaves = [np.concatenate([_distributed.host(x) for x in xs])[:size]  # per leg
                              for xs in zip(*map(jax.tree.leaves, states))]
                    write(_piece_path(out, i, j), **{f"part_{f}": v for f, v in part._asdict().items()},
                          **{f"state_{n}": x for n, x in enumerate(leaves)}, config=np.array(stamp))
                else:
                    stats = _finish(part, loop.n_steps, loop.control_dt, config.hold, int(judge.period_steps))
                    write(_chunk_path(out, i), legs=np.arange(lo, hi), config=np.array(stamp), **stats._asdict())
                if j > 0 and lead:
                    _piece_path(out, i, j - 1).unlink(missing_ok=True)
                bar.update()
                if after_write is not None:
                    after_write(i, j)
        bar.close()
        if lead:
            stats = read_stats(out, layout.n_chunks)
            write_atomic(out / IDENTIFIABILITY, lambda f: np.savez(f, **well._asdict()))
            write_atomic(out / "legs.npz", lambda f: np.savez(f, **leg_table(stats)))
            if finish is not None:
                finish(stats, dict(timing, kernel=config.kernel, block=config.block))
        _distributed.barrier("jaxleg: the Monte Carlo's files are written")
        if not lead:  # the shared folder, as process 0 wrote it
            stats = read_stats(out, layout.n_chunks)
    return stats, dict(timing, kernel=config.kernel, block=config.block)


def leg_table(stats: LegStats) -> dict:
    """One row per leg, what DIR/legs.npz holds and every number of the summary is computed from.

    ``index``; ``convergence_time`` and ``convergence_time_all_directions`` s (inf: never);
    ``initial_rel_error``, ``final_rel_error`` (all directions), ``initial_well_determined_error``,
    ``well_determined_error`` (final), ``period_mean_error`` (over the last excitation period);
    ``theta_hat``, ``theta_true`` (legs, n); ``first_moment``, ``true_first_moment`` and
    ``first_moment_error`` (legs, 2) kg m; ``com_distance``, ``true_com_distance`` (legs, 2) m,
    ``com_distance_error_mm`` and ``com_floor_mm`` (legs, 2); ``mass_true`` (legs, 2) kg;
    ``tracking_rms`` rad; ``diverged``; ``nonphysical_fraction``; ``final_error_per_param`` (legs, n).
    A diverged leg's frozen values mean nothing: its errors and tracking are +inf.
    """
    bad = np.asarray(stats.diverged, bool)
    f64 = lambda x: np.asarray(x, np.float64)
    worst = lambda x: np.where(bad.reshape(bad.shape + (1,) * (np.ndim(x) - 1)) | ~np.isfinite(x), np.inf, f64(x))
    com, true = f64(stats.com_distance), f64(stats.true_com_distance)
    first, true_first = f64(stats.first_moment), f64(stats.true_first_moment)
    return {"index": np.arange(bad.shape[0]), "true_com_distance": true, "com_distance": com,
            "convergence_time": f64(stats.convergence_time),
            "convergence_time_all_directions": f64(stats.convergence_time_all_directions),
            "initial_rel_error": f64(stats.initial_rel_error),
            "initial_well_determined_error": f64(stats.initial_well_determined_error),
            "final_rel_error": worst(stats.final_rel_error),
            "well_determined_error": worst(stats.final_well_determined_error),
            "period_mean_error": worst(stats.period_mean_error),
            "theta_hat": worst(stats.theta_hat), "theta_true": f64(stats.theta_true),
            "first_moment": first, "true_first_moment": true_first,
            "first_moment_error": worst(np.abs(first - true_first)),
            "com_distance_error_mm": worst(1e3 * np.abs(com - true)), "com_floor_mm": 1e3 * f64(stats.com_floor),
            "mass_true": f64(stats.mass_true), "tracking_rms": worst(stats.tracking_rms), "diverged": bad,
            "nonphysical_fraction": f64(stats.nonphysical_fraction),
            "final_error_per_param": worst(stats.final_error_per_param)}


def _percentile(x: np.ndarray, q: float) -> np.ndarray:
    """numpy's linear percentile along axis 0, where an infinite sample enters only the interpolations it is in.

    (np.percentile takes x_lo + 0 * (inf - x_lo) = nan when q falls exactly on a finite sample next to an inf.)
    """
    x = np.sort(np.asarray(x, np.float64), axis=0)
    position = (x.shape[0] - 1) * q / 100.0
    lo, frac = int(np.floor(position)), position - np.floor(position)
    if frac == 0.0:
        return x[lo]
    with np.errstate(invalid="ignore"):
        return x[lo] + frac * (x[lo + 1] - x[lo])


def _percentiles(x, qs) -> dict:
    """{pQ: value} over all of x along axis 0 (inf counting as inf); a percentile that is not finite is None."""
    clean = lambda v: float(v) if np.isfinite(v) else None
    values = [_percentile(x, q) for q in qs]
    return {f"p{q}": (clean(v) if np.ndim(v) == 0 else [clean(u) for u in v]) for q, v in zip(qs, values)}


def wilson_interval(successes: int, n: int, z: float = Z95) -> list[float]:
    """The Wilson score interval [lo, hi] of a binomial proportion successes / n (95 % by default)."""
    p = successes / n
    centre = (p + z**2 / (2 * n)) / (1 + z**2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / (1 + z**2 / n)
    return [max(0.0, centre - half), min(1.0, centre + half)]


def quantile_interval(x, q: float = 0.5, level: float = 0.95) -> list[float | None]:
    """A distribution-free confidence interval of the q-quantile of x, from its order statistics.

    The number of samples below the true quantile is Binomial(n, q); the interval is
    [x_(l), x_(u)] with l and u that binomial's (1 - level)/2 and (1 + level)/2 points
    (1-based order statistics; coverage at least ``level`` up to the binomial's
    discreteness). An end that is not finite (a never-converged leg) is None.
    """
    x = np.sort(np.asarray(x, np.float64))
    n = x.size
    k = np.arange(n + 1)
    log_pmf = (math.lgamma(n + 1) - np.vectorize(math.lgamma)(k + 1.0) - np.vectorize(math.lgamma)(n - k + 1.0)
               + k * math.log(q) + (n - k) * math.log1p(-q))
    cdf = np.cumsum(np.exp(log_pmf - log_pmf.max()))
    cdf /= cdf[-1]
    alpha = (1 - level) / 2
    lo = int(np.searchsorted(cdf, alpha, side="left"))  # P(B <= lo) >= alpha
    hi = int(np.searchsorted(cdf, 1 - alpha, side="left")) + 1
    clean = lambda v: float(v) if np.isfinite(v) else None
    return [clean(x[max(lo, 1) - 1]), clean(x[min(hi, n) - 1])]


def summarise(stats: LegStats, config: MonteCarloConfig, settings: LoopSettings, timing: dict,
              versions: dict, well: _identifiable.WellDetermined | None = None, p_nom: LegParams | None = None
              ) -> dict:
    """The summary.json dictionary, every number over all legs (see ``summary_of_table``).

    ``timing`` is ``run_monte_carlo``'s; its kernel and block (those that ran) replace config's.
    ``well`` (``read_well_determined(DIR)``) and ``p_nom`` add the spectrum and the weak directions in words.
    """
    summary = summary_of_table(leg_table(stats), config)
    ran = {field: timing[field] for field in ("kernel", "block") if field in timing}
    return {
        "config": config.replace(**ran).to_json(),
        "settings": _settings_json(settings),
        **summary,
        **({"identifiability": identifiability_summary(well, config.loop.params, p_nom)} if well is not None else {}),
        "plant_steps_per_s": timing["plant_steps"] / timing["run_s"] if timing["run_s"] > 0 else None,
        "compile_s": timing["compile_s"],
        "run_s": timing["run_s"],
        "devices": [f"{d.platform}:{d.device_kind}" for d in jax.devices()],
        "dtype": np.dtype(stats.final_rel_error.dtype).name,
        "seed": config.seed,
        "versions": versions,
    }


def identifiability_summary(well: _identifiable.WellDetermined, params: str, p_nom: LegParams | None) -> dict:
    """The spectrum of a run's regressor and, with p_nom, each weak direction in physical terms."""
    s = np.asarray(well.singular_values, np.float64)
    weak = [i for i in range(s.shape[0]) if i not in set(well.well_determined.tolist())]
    return {"singular_values": s.tolist(), "ratio_to_largest": (s / s[0]).tolist(), "cutoff": well.cutoff,
            "well_determined": len(well.well_determined), "period_s": well.period_s,
            "weak_directions": [] if p_nom is None else [
                f"{s[i] / s[0]:.2g} of the largest: " + _identifiable.describe(params, p_nom, well.directions[i])
                for i in weak if s[i] > s[0] * 1e-6]}


def _links(x: np.ndarray) -> dict:
    """{upper, lower}: p50 with its 95 % interval, p95 and max of a (legs, 2) per-link column, over all legs."""
    return {link: {**_percentiles(x[:, i], (50, 95)), "max": _percentiles(x[:, i], (100,))["p100"],
                   "p50_ci95": quantile_interval(x[:, i])} for i, link in enumerate(("upper", "lower"))}


def _errors(x: np.ndarray) -> dict:
    return {**_percentiles(x, (5, 50, 95)), "max": _percentiles(x, (100,))["p100"], "p50_ci95": quantile_interval(x)}


def summary_of_table(table: dict, config: MonteCarloConfig) -> dict:
    """The statistics of a per-leg table (``leg_table``, DIR/legs.npz), over all its legs.

    Fractions have the number of legs as denominator. Never-converged and diverged legs
    count as +inf convergence time, diverged legs as +inf error and tracking, so they
    enter every percentile; a percentile that falls on them is None. ``converged`` is
    judged on the well-determined directions, ``converged_all_directions`` on all
    identifiable ones.
    """
    n = int(table["index"].shape[0])
    counts = {key: int(np.sum(np.isfinite(table[column]))) for key, column in
              (("converged", "convergence_time"), ("converged_all_directions", "convergence_time_all_directions"))}
    conv = table["convergence_time"]
    return {
        "scenario": config.scenario,
        "truth": config.truth,
        "legs": n,
        "tol": config.tol,
        "hold_s": config.hold * config.loop.control_dt,
        "cutoff": config.cutoff,
        "converged": counts["converged"],
        "converged_fraction": counts["converged"] / n,
        "converged_ci95": wilson_interval(counts["converged"], n),
        "converged_all_directions": counts["converged_all_directions"],
        "converged_fraction_all_directions": counts["converged_all_directions"] / n,
        "converged_ci95_all_directions": wilson_interval(counts["converged_all_directions"], n),
        "convergence_time_s": {**_percentiles(conv, (5, 50, 95)), "p50_ci95": quantile_interval(conv)},
        "convergence_time_s_all_directions": {**_percentiles(table["convergence_time_all_directions"], (5, 50, 95)),
                                              "p50_ci95": quantile_interval(table["convergence_time_all_directions"])},
        "converged_at_start": float(np.mean(table["initial_well_determined_error"] < config.tol)),
        "initial_rel_error": _percentiles(table["initial_well_determined_error"], (5, 50, 95)),
        "final_rel_error": _errors(table["well_determined_error"]),
        "final_rel_error_period_mean": _errors(table["period_mean_error"]),
        "final_rel_error_all_directions": _errors(table["final_rel_error"]),
        "final_rel_error_per_param": _percentiles(table["final_error_per_param"], (50, 95)),
        "first_moment_error_kg_m": _links(table["first_moment_error"]),
        "com_distance_error_mm": _links(table["com_distance_error_mm"]),
        "com_floor_mm": _links(table["com_floor_mm"]),
        "com_distance_readout": "estimated first moment over the nominal mass",
        "tracking_rms": _percentiles(table["tracking_rms"], (50, 95)),
        "nonphysical": {"legs_fraction": float(np.mean(table["nonphysical_fraction"] > 0)),
                        "steps_fraction": float(np.mean(table["nonphysical_fraction"]))},
        "diverged": int(np.sum(table["diverged"])),
        "diverged_fraction": float(np.mean(table["diverged"])),
    }


def format_fraction(x: float) -> str:
    """A fraction in fixed point with at least two significant digits of x, or of 1 - x above one half: 0.00023,
    0.33, 0.99977; 0 and 1 exactly as "0" and "1" (so 1 converged leg of 16 384 never prints as 0)."""
    if x <= 0.0 or x >= 1.0:
        return "0" if x <= 0.0 else "1"
    distance = min(x, 1.0 - x)
    return f"{x:.{max(2, 1 - math.floor(math.log10(distance)))}f}"


def format_summary(summary: dict) -> str:
    """The statistics of a summary as the lines the command prints (never: a leg that did not converge)."""
    fmt = lambda x: "never" if x is None else f"{x:.3g}"
    ci = lambda pair: f"[{fmt(pair[0])}, {fmt(pair[1])}]"
    share = lambda key, suffix="": (
        f"{format_fraction(summary[key + '_fraction' + suffix])} ({summary[key + suffix]} of {summary['legs']} legs), "
        f"95 % interval [{', '.join(map(format_fraction, summary[key + '_ci95' + suffix]))}]")
    ct, fe, ie = summary["convergence_time_s"], summary["final_rel_error"], summary["initial_rel_error"]
    pm, fa = summary["final_rel_error_period_mean"], summary["final_rel_error_all_directions"]
    links = lambda name, key: [
        f"  {name + ', ' + link:34s} p50 {fmt(summary[key][link]['p50'])} {ci(summary[key][link]['p50_ci95'])}  "
        f"p95 {fmt(summary[key][link]['p95'])}  max {fmt(summary[key][link]['max'])}" for link in ("upper", "lower")]
    lines = [
        f"  {'converged fraction':34s} {share('converged')} (tol {summary['tol']:g} on the well-determined "
        f"directions, held for the last {summary['hold_s']:g} s)",
        f"  {'  on all identifiable directions':34s} {share('converged', '_all_directions')}",
        f"  {'convergence time s':34s} p5 {fmt(ct['p5'])}  p50 {fmt(ct['p50'])} {ci(ct['p50_ci95'])}  "
        f"p95 {fmt(ct['p95'])}",
        f"  {'initial relative error':34s} p5 {fmt(ie['p5'])}  p50 {fmt(ie['p50'])}  p95 {fmt(ie['p95'])}; "
        f"within tol at t = 0: {summary['converged_at_start']:.3f}",
        f"  {'final relative error':34s} p5 {fmt(fe['p5'])}  p50 {fmt(fe['p50'])} {ci(fe['p50_ci95'])}  "
        f"p95 {fmt(fe['p95'])}  max {fmt(fe['max'])}  (truth: {summary['truth']})",
        f"  {'  its mean over the last period':34s} p50 {fmt(pm['p50'])} {ci(pm['p50_ci95'])}  p95 {fmt(pm['p95'])}",
        f"  {'  on all identifiable directions':34s} p50 {fmt(fa['p50'])} {ci(fa['p50_ci95'])}  p95 {fmt(fa['p95'])}",
        *links("first-moment error kg m", "first_moment_error_kg_m"),
        *links("CoM distance error mm", "com_distance_error_mm"),
        *links("  mass floor (m c / m_nom) mm", "com_floor_mm"),
        f"  {'tracking RMS rad':34s} p50 {fmt(summary['tracking_rms']['p50'])}  "
        f"p95 {fmt(summary['tracking_rms']['p95'])}",
        f"  {'non-physical estimates':34s} in {summary['nonphysical']['legs_fraction']:.3f} of the legs, "
        f"{summary['nonphysical']['steps_fraction']:.3f} of the steps",
        f"  {'diverged legs':34s} {summary['diverged']} ({summary['diverged_fraction']:.3f})",
    ]
    if "identifiability" in summary:
        ident = summary["identifiability"]
        lines.insert(2, f"  {'well-determined directions':34s} {ident['well_determined']} of "
                        f"{len(ident['singular_values'])} (singular value >= {ident['cutoff']:g} x the largest, "
                        f"over {ident['period_s']:g} s of the reference)")
        lines[3:3] = [f"  {'  weak':34s} {w}" for w in ident["weak_directions"]]
    return "\n".join(lines)
