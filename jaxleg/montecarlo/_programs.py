"""The compiled programs of a run (each device vmaps its own block of legs) and their cache, the kernel choice."""

from __future__ import annotations

import time
import warnings
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg import _closed_loop, _kernel, _perturb, _step, _xla
from jaxleg._defaults import PALLAS_BLOCK
from jaxleg._loop_config import LoopConfig, LoopSettings
from jaxleg._params import LegParams
from jaxleg.montecarlo._config import MonteCarloConfig
from jaxleg.montecarlo._stats import Criteria, log_records, readout, segment_stats, step_record


class Shared(NamedTuple):
    """What every leg of a run shares: traced arguments of the programs, replicated on every device."""

    setup: _step.Setup  # built once per run (make_setup): the model, the truth, the nominal estimate
    reference: object
    settings: LoopSettings
    judge: Criteria  # the tolerance and the well-determined directions


def shared_values(loop: LoopConfig, p_nom: LegParams, reference, settings: LoopSettings, judge: Criteria) -> Shared:
    """The run's shared values, its Setup computed once (one compiled program, not op by op)."""
    return Shared(jax.jit(_step.make_setup, static_argnums=0)(loop, p_nom), reference, settings, judge)


class Programs(NamedTuple):
    """A run's jitted programs, each for devices x block legs, and the sharding of their legs axis."""

    init: Callable  # (shared, legs, keys) -> LoopState
    build_segment: Callable  # n -> the program of n control steps (``segment``)
    sharding: jax.sharding.NamedSharding  # the legs axis over all devices
    built: dict  # the segment programs built so far, by n

    def segment(self, n: int) -> Callable:
        """(shared, k0, legs, keys, state) -> (state, Partial) over n control steps, built once for each n."""
        if n not in self.built:
            self.built[n] = self.build_segment(n)
        return self.built[n]


_PROGRAMS: dict = {}  # programs that take the shared values as arguments, by everything static they depend on
_COMPILED: dict = {}  # their executables, by program, name and argument signature


def make_programs(config: MonteCarloConfig, shared: Shared, mjx_model) -> tuple[Programs, tuple | None]:
    """The per-round programs (each device vmaps its own block of legs), and the key they are cached by.

    Every device runs the program of one block, whatever the device count, so a leg's
    numbers do not depend on how many devices share the work. The vmapped programs take
    the shared values as arguments, so runs that differ only in settings, reference
    coefficients or nominal leg reuse one compiled program; the Pallas kernels fold them
    in as constants, and the MJX plant's template is folded in too, so those are built per run.
    """
    loop = config.loop
    key = None if (config.execution.kernel == "pallas" or loop.plant == "mjx") else (
        loop, config.convergence.hold, config.execution.unroll, tuple(jax.devices()), jax.tree.structure(shared))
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
        stats = lambda lg, p: segment_stats(*log_records(sh.judge.rows, lg), k0, loop.n_steps, sh.judge,
                                            loop.control_dt, read, p)
        return state, jax.vmap(stats)(log, p_true)

    def segment_leg(n, sh, k0, p_true, key, state):
        # each step's statistics taken inside the scan: the Log's (K, n) estimates of every leg, held and read
        # after it, were 1 100 MiB of temporaries a device for 512 Panda arms over 2 s (benchmarks/README.md)
        state, records, last = _closed_loop.segment_kept(loop._replace(n_steps=n), p_true, sh.setup, sh.reference,
                                                         sh.settings, key, state, k0,
                                                         lambda row: step_record(sh.judge.rows, row), mjx_model,
                                                         unroll=config.execution.unroll)
        return state, segment_stats(records, last, k0, loop.n_steps, sh.judge, loop.control_dt,
                                    readout(loop.params, sh.setup.model.p_nom), p_true)

    def on_devices(fn, specs):
        # check_vma off: MJX's step loops carry fields (qacc_warmstart) that start device-invariant. XLA's default
        # options, not compiler_options(): its older CPU emitters, faster for one leg's program, run a batched
        # block no faster (the leg) or slower (a robot) and compile it slower (benchmarks/README.md).
        in_axes = tuple(None if s == shared_spec else 0 for s in specs)
        return jax.jit(jax.shard_map(jax.vmap(fn, in_axes=in_axes), mesh=mesh, in_specs=specs,
                                     out_specs=legs_spec, check_vma=False))

    def build_segment(n):
        specs = (shared_spec, shared_spec) + (legs_spec,) * 3
        if config.execution.kernel == "pallas":
            return _xla.jit(jax.shard_map(lambda sh, k0, *leg: segment_kernel(n, sh, k0, *leg), mesh=mesh,
                                          in_specs=specs, out_specs=legs_spec, check_vma=False))
        return on_devices(lambda sh, k0, *leg: segment_leg(n, sh, k0, *leg), specs)
    programs = Programs(on_devices(init_leg, (shared_spec,) + (legs_spec,) * 2), build_segment,
                        jax.sharding.NamedSharding(mesh, legs_spec), {})
    if key is not None:
        _PROGRAMS[key] = programs
    return programs, key


def pallas_fits(block: int) -> bool:
    return block % PALLAS_BLOCK == 0 or block & (block - 1) == 0


def kernel_choice(config: MonteCarloConfig, p_nom: LegParams, reference, settings: LoopSettings,
                  devices: int | None = None) -> tuple[str, str]:
    """The kernel a ``kernel="auto"`` configuration runs on ``devices`` (default all), and why.

    ("pallas", "") on a GPU for a float32 run of the JAX plant whose block (see
    ``MonteCarloConfig.block_on``) suits the kernels, whose kernels trace on this
    JAX and, for a robot, whose control step is within the kernels' budget
    (``_kernel.KERNEL_BUDGET``; the leg's are all within it); otherwise ("xla", the
    first reason it does not apply). A configuration naming its kernel gets that one and "".
    """
    if config.execution.kernel != "auto":
        return config.execution.kernel, ""
    platform = jax.default_backend()
    block = config.block_on(devices or jax.device_count())
    if platform != "gpu":
        return "xla", f"the Pallas kernels run on GPUs, this is {platform}"
    if config.loop.plant != "jax":
        return "xla", f"loop.plant = {config.loop.plant!r}: the kernels evaluate jaxleg's own plant"
    if p_nom.mass.dtype != jnp.float32:
        return "xla", f"{p_nom.mass.dtype}: the kernels are measured in float32 only"
    if not pallas_fits(block):
        return "xla", f"{block} legs per device: the kernels need a multiple of {PALLAS_BLOCK} or a power of 2"
    reason = _kernel_failure(config, p_nom, reference, settings) or _over_budget(config, p_nom, reference, settings)
    return ("xla", reason) if reason else ("pallas", "")


def _one_step_trace(config: MonteCarloConfig, p_nom: LegParams, reference, settings: LoopSettings,
                    budget: int | None = None):
    """The kernels' loop of one leg and one control step, as a function to trace (``jax.eval_shape``)."""
    loop = config.loop._replace(n_steps=1)

    def trace():
        leg = _perturb.perturb(jax.random.key(config.population.seed), p_nom, 1)
        state = jax.vmap(lambda p: _closed_loop.initial_state(loop, p, p_nom, reference, settings,
                                                              jax.random.key(0)))(leg)
        return _kernel.rollout_legs(loop, leg, p_nom, reference, settings, state, 0, keys=jax.random.split(
            jax.random.key(0), 1), block=1, interpret=True, budget=budget)
    return trace


def _kernel_failure(config: MonteCarloConfig, p_nom: LegParams, reference, settings: LoopSettings) -> str | None:
    """Why the kernels cannot trace on this (untested) JAX, or None (``_kernel.fallback_reason``)."""
    return _kernel.fallback_reason(lambda: jax.eval_shape(_one_step_trace(config, p_nom, reference, settings)))


def _over_budget(config: MonteCarloConfig, p_nom, reference, settings: LoopSettings) -> str | None:
    """Why a robot's control step is too long for the kernels (``_kernel.KERNEL_BUDGET``), or None."""
    if not hasattr(p_nom, "robot"):
        return None
    try:
        jax.eval_shape(_one_step_trace(config, p_nom, reference, settings, _kernel.KERNEL_BUDGET))
    except _kernel.OverBudget as error:
        return (f"the robot {p_nom.robot.name!r}'s control step is {error}: Triton would compile it for minutes, "
                "the vmapped loop runs it")
    return None


def kernel_or_fallback(config: MonteCarloConfig, p_nom: LegParams, reference, settings: LoopSettings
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
    return treedef, tuple((np.shape(x), str(getattr(x, "dtype", type(x))), getattr(x, "sharding", None))
                          for x in leaves)


class Executables:
    """A run's programs compiled on first use (every round has the same shapes), the compile time added to
    ``timing["compile_s"]``. Programs with a cache key keep their executables for later runs in this process
    (``_COMPILED``); those built per run (the Pallas kernels, the MJX plant: cache_key None) for this run only."""

    def __init__(self, cache_key: tuple | None, timing: dict):
        self.cache_key, self.timing = cache_key, timing
        self.store = _COMPILED if cache_key is not None else {}

    def __call__(self, name, fn, *args):
        slot = (self.cache_key, name, _signature(args))
        if slot not in self.store:
            start = time.perf_counter()
            self.store[slot] = fn.lower(*args).compile()
            self.timing["compile_s"] += time.perf_counter() - start
        return self.store[slot](*args)
