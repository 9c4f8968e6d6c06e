"""``run_monte_carlo``: plan the run, open its folder, run the chunks, finish.

Legs chunk i, time chunk j: its state and statistics so far go to
``out/piece_i_j.npz``, the last time chunk's final statistics to ``out/chunk_i.npz``
(and the pieces are removed), and when every chunk is done the per-leg table to
``out/legs.npz`` (``leg_table``). Measurement noise is keyed per leg by (seed, leg
index). The timing (compile_s, run_s, plant_steps) is the folder's total over all
the runs that computed it, so a rerun of a finished folder reports the original; it
also names the kernel and block that ran (what "auto" and block 0 resolved to).

Across processes: after ``jax.distributed.initialize()`` (on CPUs with
``jax_cpu_collectives_implementation`` set to "gloo"), every process calls
``run_monte_carlo`` with the same arguments and the same ``out`` (a shared folder).
The legs mesh spans all processes' devices; process 0 writes the folder, every
process gets the same LegStats. A process started with other arguments is refused
on every process (ValueError naming the fields, before any work).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg import _closed_loop, _controllers, _distributed, _folder, _identifiable, _perturb
from jaxleg._defaults import PALLAS_BLOCK
from jaxleg._errors import ConfigError
from jaxleg._loop_config import LoopSettings
from jaxleg._params import LegParams
from jaxleg.montecarlo._config import MonteCarloConfig
from jaxleg.montecarlo._output import Layout, RunFolder, available_bytes, estimate_bytes, pinned
from jaxleg.montecarlo._programs import (Executables, Programs, kernel_choice, kernel_or_fallback, make_programs,
                                         pallas_fits, shared_values)
from jaxleg.montecarlo._stats import LegStats, criteria, finish_stats, join


class Plan(NamedTuple):
    """A run as it will go: its configuration with the kernel and block that run, how it is cut, what pins it."""

    config: MonteCarloConfig
    layout: Layout
    wanted: dict  # DIR/config.json
    stamp: str  # its hash, in every piece and chunk


def make_plan(config: MonteCarloConfig, p_nom: LegParams, reference, settings: LoopSettings) -> Plan:
    """Check the inputs, resolve kernel "auto" and block 0, check the memory; ConfigError naming a bad field."""
    config.validate()
    _closed_loop.check_inputs(p_nom, reference, settings)
    if config.execution.kernel == "pallas":
        config = kernel_or_fallback(config, p_nom, reference, settings)
    devices = jax.device_count()
    config = config.replace(kernel=kernel_choice(config, p_nom, reference, settings, devices)[0])
    block = config.block_on(devices)
    if config.execution.kernel == "pallas" and not pallas_fits(block):
        raise ConfigError("MonteCarloConfig.block", f"{block} legs per device with kernel 'pallas'; expected a "
                          f"multiple of {PALLAS_BLOCK} or a power of 2 (set chunk or block)")
    config = config.replace(block=block)  # the block used is part of the result (float32 rounds per program)
    n_params = _controllers.nominal_theta(config.loop.params, p_nom).shape[0]
    need = estimate_bytes(config, n_params, np.dtype(p_nom.mass.dtype).itemsize)
    if need > (have := available_bytes()):
        raise ConfigError("MonteCarloConfig.legs", f"{config.population.legs}: the run needs at least "
                          f"{need / 2**30:.3g} GiB at once, more than the {have / 2**30:.3g} GiB here; run fewer "
                          "legs (or several folders)")
    n_steps, legs, chunk = config.loop.n_steps, config.population.legs, config.execution.chunk
    span = config.execution.time_chunk or n_steps
    times = [(k0, min(span, n_steps - k0)) for k0 in range(0, n_steps, span)]
    layout = Layout(-(-legs // chunk), block * devices, times, chunk, legs)
    wanted = pinned(config, p_nom, reference, settings)
    return Plan(config, layout, wanted, _folder.stamp(wanted))


class Work(NamedTuple):
    """What the chunks are computed from, on the devices."""

    well: _identifiable.WellDetermined  # the directions the legs are judged on
    programs: Programs
    cache_key: tuple | None  # the programs' (None: built for this run)
    shared: object  # the programs' shared values (``Shared``), replicated
    legs: LegParams  # every leg of the run, on the host
    noise_key: jax.Array  # leg n's measurement noise is keyed by fold_in(noise_key, n)
    state: object  # the loop state's tree structure


def prepare(plan: Plan, p_nom: LegParams, reference, settings: LoopSettings) -> Work:
    """The well-determined directions, the programs, the legs and their keys (seeded by the population)."""
    config, pop = plan.config, plan.config.population
    well = _identifiable.well_determined(config.loop, p_nom, reference, settings, config.convergence.cutoff)
    shared = shared_values(config.loop, p_nom, reference, settings, criteria(config, well, p_nom.mass.dtype))
    mjx_model = _closed_loop.mjx_base_model(p_nom, config.loop) if config.loop.plant == "mjx" else None
    programs, cache_key = make_programs(config, shared, mjx_model)
    legs = _perturb.perturb(jax.random.key(pop.seed), p_nom, pop.legs, com_spread=pop.spread,
                            mass_spread=pop.mass_spread, inertia_spread=pop.inertia_spread,
                            distribution=pop.distribution)
    replicated = jax.sharding.NamedSharding(programs.sharding.mesh, jax.sharding.PartitionSpec())
    work = Work(well, programs, cache_key, jax.tree.map(lambda x: _distributed.put(x, replicated), shared), legs,
                jax.random.fold_in(jax.random.key(pop.seed), 1), None)
    first_legs, first_keys = round_args(work, plan.layout.rows(0))[0]
    return work._replace(state=jax.tree.structure(jax.eval_shape(programs.init, work.shared, first_legs,
                                                                 first_keys)))


def round_args(work: Work, rows: np.ndarray) -> list:
    """Each round's (legs, noise keys) on the devices, for the legs of rows (rounds, width)."""
    put = lambda x: _distributed.put(x, work.programs.sharding)
    return [(jax.tree.map(lambda x: put(x[r]), work.legs),
             put(jax.vmap(lambda n: jax.random.fold_in(work.noise_key, n))(jnp.asarray(r)))) for r in rows]


def _per_leg(xs, size: int) -> np.ndarray:
    """The rounds' outputs xs joined on the host, the padding dropped: (size, ...)."""
    return np.concatenate([_distributed.host(x) for x in xs])[:size]


def run_chunk(plan: Plan, work: Work, folder: RunFolder, compiled: Executables, i: int, j0: int,
              after_piece: Callable[[int], None]) -> None:
    """Legs chunk i from its time chunk j0 on, each time chunk written as it ends; after_piece(j) after each."""
    layout, loop = plan.layout, plan.config.loop
    (lo, hi), rows = layout.legs(i), layout.rows(i)
    rounds = round_args(work, rows)
    if j0 == 0:
        states, part = [compiled("init", work.programs.init, work.shared, lg, k) for lg, k in rounds], None
    else:
        part, leaves = folder.read_piece(i, j0 - 1)
        put = lambda x: _distributed.put(x, work.programs.sharding)
        states = [jax.tree.unflatten(work.state, [put(x[row - lo]) for x in leaves]) for row in rows]
    for j in range(j0, len(layout.times)):
        k0, n = layout.times[j]
        start, compiling = time.perf_counter(), folder.timing["compile_s"]
        results = [compiled(("segment", n), work.programs.segment(n), work.shared, jnp.asarray(k0), lg, k, st)
                   for (lg, k), st in zip(rounds, states)]
        states = [r[0] for r in results]
        part = join(part, jax.tree.map(lambda *x: _per_leg(x, hi - lo), *[r[1] for r in results]))
        folder.timing["run_s"] += time.perf_counter() - start - (folder.timing["compile_s"] - compiling)
        folder.timing["plant_steps"] += (hi - lo) * n * loop.substeps
        if j + 1 < len(layout.times):
            folder.write_piece(i, j, part, [_per_leg(xs, hi - lo) for xs in zip(*map(jax.tree.leaves, states))])
        else:
            folder.write_chunk(i, j, np.arange(lo, hi), finish_stats(part, loop.n_steps, loop.control_dt,
                                                                     plan.config.convergence.hold,
                                                                     int(work.shared.judge.period_steps)))
        after_piece(j)


def run_monte_carlo(config: MonteCarloConfig, p_nom: LegParams, reference, settings: LoopSettings, out: Path, *,
                    progress: bool = True, after_write: Callable[[int, int], None] | None = None,
                    finish: Callable[[LegStats, dict], None] | None = None) -> tuple[LegStats, dict]:
    """Run (or resume) the Monte Carlo in folder ``out``; returns (LegStats of all legs, timing dict).

    The files it writes, and runs of several processes: see this module's docstring.
    ``after_write(i, j)`` is called after each file is written (tests use it to interrupt a
    run). ``finish(stats, timing)`` is called by process 0 once legs.npz is written, with the
    folder still locked: what it writes there (the command's summary.json and plot) no
    second run can interleave with. With ``kernel="pallas"`` on a JAX release outside
    ``jaxleg._kernel.TESTED_JAX``, the kernels are traced on one leg first; where that
    fails the run warns (RuntimeWarning, with the error) and runs the vmapped loop,
    pinned as ``kernel="xla"``.

    Raises ValueError (``FolderError``) naming the file and what to do when the folder is in
    use by another process, pinned to another configuration, or holds a damaged file; nothing
    is computed then.
    """
    from tqdm.auto import tqdm

    plan = make_plan(config, p_nom, reference, settings)
    _distributed.check_runtime()
    _distributed.agree({**plan.wanted, "out": str(Path(out).resolve())}, "configuration", _folder.differences)
    with RunFolder(out, plan.wanted, plan.stamp) as folder:
        work = prepare(plan, p_nom, reference, settings)
        done = folder.done(plan.layout, work.state.num_leaves)
        compiled = Executables(work.cache_key, folder.timing)
        layout = plan.layout
        with tqdm(total=layout.n_chunks * len(layout.times), initial=sum(done.values()), desc="Monte Carlo pieces",
                  disable=not (progress and folder.lead)) as bar:  # closed on an error too: it ends its line
            for i in range(layout.n_chunks):
                if done.get(i, 0) < len(layout.times):
                    run_chunk(plan, work, folder, compiled, i, done.get(i, 0),
                              lambda j: (bar.update(), after_write and after_write(i, j)))
        report = dict(folder.timing, kernel=plan.config.execution.kernel, block=plan.config.execution.block)
        stats = folder.finish(layout.n_chunks, work.well, finish, report)
    return stats, report
