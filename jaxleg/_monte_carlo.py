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
``DIR`` atomically (temporary file, then rename); a rerun with the same folder
and configuration resumes from there, so an interruption loses at most the
piece in flight. ``DIR/config.json`` pins the configuration and the loop
settings: a folder written under others is refused.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg import _closed_loop, _perturb, _xla
from jaxleg._closed_loop import LoopConfig, LoopSettings
from jaxleg._io import write_atomic
from jaxleg._params import LegParams


KERNELS = ("xla", "pallas")
PALLAS_BLOCK = 128  # legs per Pallas program
ERROR_STRIDE = 10  # control steps between the stored samples of the error history (0.1 s at 100 Hz)
TRACKING_WINDOW_S = 2.0  # tracking RMS over the run's last 2 s


class LegStats(NamedTuple):
    """Per-leg statistics of one rollout (leading axis: legs)."""

    rel_error: jax.Array  # (K / ERROR_STRIDE,) relative error on the identifiable combinations, every 0.1 s
    final_error_per_param: jax.Array  # (n,) |theta_hat - theta| / |theta| per parameter at the end
    final_rel_error: jax.Array  # ()
    convergence_time: jax.Array  # () s; inf if the error does not stay below tol to the end
    tracking_rms: jax.Array  # () rad over the last 2 s
    nonphysical_fraction: jax.Array  # () of the control steps whose estimate was not a physical leg
    diverged: jax.Array  # () bool


class _Partial(NamedTuple):
    """Per-leg statistics of the steps run so far, what a time chunk adds to."""

    rel_error: jax.Array  # (k / ERROR_STRIDE,) the error history so far
    last_above: jax.Array  # () int32, the last step whose error was >= tol (-1: none yet)
    tracking_sq: jax.Array  # () rad^2, sum of squared tracking errors inside the final window
    final_error_per_param: jax.Array  # (n,) as of the last step run
    final_rel_error: jax.Array  # ()
    nonphysical_steps: jax.Array  # () int32, steps so far whose estimate was not a physical leg
    diverged: jax.Array  # () bool


def _window(total_steps: int, control_dt: float) -> int:
    return min(total_steps, int(round(TRACKING_WINDOW_S / control_dt)))


def _segment_stats(log: _closed_loop.Log, k0, total_steps: int, tol, control_dt: float) -> _Partial:
    """The statistics of one leg's Log of steps k0, k0 + 1, ... of a run of total_steps."""
    k = k0 + jnp.arange(log.rel_error.shape[0])
    above = ~(log.rel_error < tol)
    in_window = (k >= total_steps - _window(total_steps, control_dt))[:, None]
    theta, theta_hat = log.theta_true[-1], log.theta_hat[-1]
    per_param = jnp.abs(theta_hat - theta) / jnp.maximum(jnp.abs(theta), jnp.finfo(theta.dtype).tiny)
    return _Partial(log.rel_error[::ERROR_STRIDE], jnp.max(jnp.where(above, k, -1)).astype(jnp.int32),
                    jnp.sum(jnp.where(in_window, (log.q - log.q_ref) ** 2, 0.0)), per_param,
                    log.rel_error[-1], jnp.sum(~log.physical).astype(jnp.int32), log.diverged[-1])


def _join(before: _Partial | None, after: _Partial) -> _Partial:
    """The statistics of two consecutive pieces of a run (host arrays, legs leading)."""
    if before is None:
        return after
    return after._replace(rel_error=np.concatenate([before.rel_error, after.rel_error], axis=-1),
                          last_above=np.maximum(before.last_above, after.last_above),
                          tracking_sq=before.tracking_sq + after.tracking_sq,
                          nonphysical_steps=before.nonphysical_steps + after.nonphysical_steps)


def _finish(part: _Partial, total_steps: int, tol, control_dt: float) -> LegStats:
    """LegStats of a whole run from its accumulated statistics (numpy or jax arrays)."""
    xp = jnp if isinstance(part.final_rel_error, jax.Array) else np
    ok = (part.last_above < total_steps - 1) & ~part.diverged
    conv = xp.where(ok, (part.last_above + 1) * control_dt, xp.inf).astype(part.final_rel_error.dtype)
    rms = xp.sqrt(part.tracking_sq / (4 * _window(total_steps, control_dt)))
    nonphysical = (part.nonphysical_steps / total_steps).astype(part.final_rel_error.dtype)
    return LegStats(part.rel_error, part.final_error_per_param, part.final_rel_error, conv, rms, nonphysical,
                    part.diverged)


def leg_stats(log: _closed_loop.Log, tol, control_dt: float) -> LegStats:
    """Statistics of one leg's whole Log; convergence is the first time rel_error < tol holds to the end."""
    total = log.rel_error.shape[0]
    return _finish(_segment_stats(log, 0, total, tol, control_dt), total, tol, control_dt)


class MonteCarloConfig(NamedTuple):
    """Everything that defines a Monte Carlo result (stored in DIR/config.json)."""

    loop: LoopConfig
    trajectory: str  # "multisine" or "quintic"
    legs: int
    spread: float  # CoM-distance spread (see jaxleg.perturb)
    forgetting: float
    tol: float
    chunk: int  # legs per chunk
    dtype: str
    seed: int
    time_chunk: int = 0  # control steps per time chunk, a multiple of ERROR_STRIDE; 0: the whole run
    block: int = 0  # legs per vectorised block; 0: chunk / device count (fix it for equal results anywhere)
    mass_spread: float = 0.0
    inertia_spread: float = 0.0
    distribution: str = "uniform"
    kernel: str = "xla"  # "xla": the rollout vmapped; "pallas": each control step a few Pallas kernels (GPU)

    def validate(self) -> "MonteCarloConfig":
        """Raise ValueError naming the first bad field; return self."""
        self.loop.validate()
        for field in ("legs", "chunk"):
            value = getattr(self, field)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"MonteCarloConfig.{field} = {value!r}; expected an integer >= 1")
        if not (isinstance(self.time_chunk, int) and self.time_chunk >= 0 and self.time_chunk % ERROR_STRIDE == 0):
            raise ValueError(f"MonteCarloConfig.time_chunk = {self.time_chunk!r}; expected 0 or a multiple of "
                             f"{ERROR_STRIDE} control steps ({ERROR_STRIDE * self.loop.control_dt:g} s)")
        if not (isinstance(self.block, int) and self.block >= 0 and (self.block == 0 or self.chunk % self.block == 0)):
            raise ValueError(f"MonteCarloConfig.block = {self.block!r}; expected 0 or a divisor of chunk = {self.chunk}")
        if self.kernel not in KERNELS:
            raise ValueError(f"MonteCarloConfig.kernel = {self.kernel!r}; expected one of {KERNELS}")
        if self.kernel == "pallas" and self.loop.plant != "jax":
            raise ValueError(f"MonteCarloConfig.kernel = 'pallas' with loop.plant = {self.loop.plant!r}; "
                             "expected the 'jax' plant (the kernel evaluates jaxleg's own dynamics)")
        if self.distribution not in _perturb.DISTRIBUTIONS:
            raise ValueError(f"MonteCarloConfig.distribution = {self.distribution!r}; "
                             f"expected one of {_perturb.DISTRIBUTIONS}")
        return self

    def to_json(self) -> dict:
        return {**self._asdict(), "loop": self.loop._asdict()}


def _settings_json(settings: LoopSettings) -> dict:
    leaves = jax.tree_util.tree_leaves_with_path(settings)
    return {jax.tree_util.keystr(path): np.asarray(x, np.float64).tolist() for path, x in leaves}


class _Programs(NamedTuple):
    init: Callable  # (legs, keys) -> LoopState, for devices x block legs
    segment: Callable  # (n) -> jitted (k0, legs, keys, state) -> (state, _Partial) over n control steps
    sharding: jax.sharding.NamedSharding  # the legs axis over all devices


def _programs(config: MonteCarloConfig, p_nom, reference, settings, mjx_model) -> _Programs:
    """The per-round programs: each device vmaps its own block of legs (``shard_map``).

    Every device runs the program of one block, whatever the device count, so a leg's
    numbers do not depend on how many devices share the work.
    """
    loop = config.loop
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("legs",))
    legs_spec, shared_spec = jax.sharding.PartitionSpec("legs"), jax.sharding.PartitionSpec()

    def init_leg(p_true, key):
        return _closed_loop.initial_state(loop, p_true, p_nom, reference, settings, key)

    def segment_kernel(n, k0, p_true, key, state):
        del key  # no measurement noise (rollout_legs refuses it)
        state, log = _closed_loop.rollout_legs(loop._replace(n_steps=n), p_true, p_nom, reference, settings, state,
                                               k0, block=min(PALLAS_BLOCK, p_true.mass.shape[0]),
                                               interpret=jax.devices()[0].platform == "cpu")
        return state, jax.vmap(lambda lg: _segment_stats(lg, k0, loop.n_steps, config.tol, loop.control_dt))(log)

    def segment_leg(n, k0, p_true, key, state):
        state, log = _closed_loop.rollout_segment(loop._replace(n_steps=n), p_true, p_nom, reference, settings,
                                                  key, state, k0, mjx_model)
        return state, _segment_stats(log, k0, loop.n_steps, config.tol, loop.control_dt)

    def on_devices(fn, specs):
        # check_vma off: MJX's step loops carry fields (qacc_warmstart) that start device-invariant
        return _xla.jit(jax.shard_map(jax.vmap(fn, in_axes=tuple(None if s == shared_spec else 0 for s in specs)),
                                     mesh=mesh, in_specs=specs, out_specs=legs_spec, check_vma=False))

    segments = {}

    def segment(n):
        if n not in segments:
            specs = (shared_spec,) + (legs_spec,) * 3
            if config.kernel == "pallas":
                segments[n] = _xla.jit(jax.shard_map(lambda k0, *leg: segment_kernel(n, k0, *leg), mesh=mesh,
                                                    in_specs=specs, out_specs=legs_spec, check_vma=False))
            else:
                segments[n] = on_devices(lambda k0, *leg: segment_leg(n, k0, *leg), specs)
        return segments[n]
    return _Programs(on_devices(init_leg, (legs_spec,) * 2), segment, jax.sharding.NamedSharding(mesh, legs_spec))


def _check_folder(out: Path, config: MonteCarloConfig, settings: LoopSettings) -> None:
    out.mkdir(parents=True, exist_ok=True)
    pinned = out / "config.json"
    wanted = json.loads(json.dumps({**config.to_json(), "settings": _settings_json(settings)}))
    if pinned.exists():
        found = json.loads(pinned.read_text())
        if found != wanted:
            flat = lambda d: {**{k: v for k, v in d.items() if k != "settings"},
                              **{f"settings{k}": v for k, v in d.get("settings", {}).items()}}
            f, w = flat(found), flat(wanted)
            diff = sorted(k for k in set(f) | set(w) if f.get(k) != w.get(k))
            raise ValueError(f"{out} holds a Monte Carlo run with another configuration (differs in {diff}); "
                             "use a new --out folder or delete this one")
    else:
        write_atomic(pinned, lambda f: f.write(json.dumps(wanted, indent=2).encode()))


def _save(path: Path, **arrays) -> None:
    write_atomic(path, lambda f: np.savez(f, **arrays))


def _piece_path(out: Path, i: int, j: int) -> Path:
    return out / f"piece_{i:05d}_{j:03d}.npz"


def _chunk_path(out: Path, i: int) -> Path:
    return out / f"chunk_{i:05d}.npz"


def read_stats(out: Path, n_chunks: int) -> LegStats:
    """The per-leg statistics of a finished run in folder out (its n_chunks chunk files), legs in order."""
    chunks = [np.load(_chunk_path(Path(out), i)) for i in range(n_chunks)]
    return LegStats(**{k: np.concatenate([c[k] for c in chunks]) for k in LegStats._fields})


def run_monte_carlo(config: MonteCarloConfig, p_nom: LegParams, reference, settings: LoopSettings,
                    out: Path, *, progress: bool = True, after_write: Callable[[int, int], None] | None = None):
    """Run (or resume) the Monte Carlo in folder ``out``; returns (LegStats of all legs, timing dict).

    Legs chunk i, time chunk j: its state and statistics so far go to
    ``out/piece_i_j.npz``, the last time chunk's final statistics to
    ``out/chunk_i.npz`` (and the pieces are removed). ``after_write(i, j)`` is
    called after each file is written (tests use it to interrupt a run).
    Measurement noise is keyed per leg by (seed, leg index).
    """
    from tqdm.auto import tqdm

    config.validate()
    loop, devices = config.loop, jax.device_count()
    block = config.block or -(-config.chunk // devices)
    if config.kernel == "pallas" and block % PALLAS_BLOCK and block & (block - 1):
        raise ValueError(f"MonteCarloConfig.block = {block} legs per device with kernel 'pallas'; expected a "
                         f"multiple of {PALLAS_BLOCK} or a power of 2 (set chunk or block)")
    out = Path(out)
    _check_folder(out, config, settings)
    legs_all = _perturb.perturb(jax.random.key(config.seed), p_nom, config.legs, com_spread=config.spread,
                                mass_spread=config.mass_spread, inertia_spread=config.inertia_spread,
                                distribution=config.distribution)
    noise_key = jax.random.fold_in(jax.random.key(config.seed), 1)
    mjx_model = _closed_loop.mjx_base_model(p_nom, loop) if loop.plant == "mjx" else None
    programs = _programs(config, p_nom, reference, settings, mjx_model)
    width = block * devices  # legs per round: one block on each device
    span = config.time_chunk or loop.n_steps
    times = [(k0, min(span, loop.n_steps - k0)) for k0 in range(0, loop.n_steps, span)]
    n_chunks = -(-config.legs // config.chunk)
    finished = lambda i: _chunk_path(out, i).exists()
    done = lambda i: len(times) if finished(i) else max(
        (j + 1 for j in range(len(times)) if _piece_path(out, i, j).exists()), default=0)
    bar = tqdm(total=n_chunks * len(times), initial=sum(done(i) for i in range(n_chunks)),
               desc="Monte Carlo pieces", disable=not progress)
    compile_s, run_s, steps = 0.0, 0.0, 0
    compiled = {}

    def call(name, fn, *args):
        """fn(*args), compiled on first use (every round has the same shapes)."""
        nonlocal compile_s
        if name not in compiled:
            start = time.perf_counter()
            compiled[name] = fn.lower(*args).compile()
            compile_s += time.perf_counter() - start
        return compiled[name](*args)

    put = lambda x: jax.device_put(x, programs.sharding)
    for i in range(n_chunks):
        if finished(i):
            continue
        lo, hi = i * config.chunk, min(config.legs, (i + 1) * config.chunk)
        size = hi - lo
        rounds = -(-size // width)
        idx = np.minimum(np.arange(lo, lo + rounds * width), hi - 1).reshape(rounds, width)  # padded: last leg
        legs = [jax.tree.map(lambda x: put(x[r]), legs_all) for r in idx]
        keys = [put(jax.vmap(lambda n: jax.random.fold_in(noise_key, n))(jnp.asarray(r))) for r in idx]
        j0 = done(i)
        if j0 == 0:
            states, part = [call("init", programs.init, l, k) for l, k in zip(legs, keys)], None
        else:
            saved = np.load(_piece_path(out, i, j0 - 1))
            treedef = jax.tree.structure(jax.eval_shape(programs.init, legs[0], keys[0]))
            states = [jax.tree.unflatten(treedef, [put(saved[f"state_{n}"][r]) for n in range(treedef.num_leaves)])
                      for r in range(rounds)]
            part = _Partial(**{f: saved[f"part_{f}"] for f in _Partial._fields})
        for j in range(j0, len(times)):
            k0, n = times[j]
            start, compiling = time.perf_counter(), compile_s
            results = [call(("segment", n), programs.segment(n), jnp.asarray(k0), l, k, st)
                       for l, k, st in zip(legs, keys, states)]
            states = [r[0] for r in results]
            piece = jax.tree.map(lambda *x: np.concatenate([np.asarray(v) for v in x])[:size],
                                 *[r[1] for r in results])
            run_s += time.perf_counter() - start - (compile_s - compiling)  # the run alone, not its compile
            steps += size * n * loop.substeps
            part = _join(part, piece)
            if j + 1 < len(times):
                leaves = [np.stack([np.asarray(x) for x in xs]) for xs in zip(*map(jax.tree.leaves, states))]
                _save(_piece_path(out, i, j), **{f"part_{f}": v for f, v in part._asdict().items()},
                      **{f"state_{n}": x for n, x in enumerate(leaves)})
            else:
                stats = _finish(part, loop.n_steps, config.tol, loop.control_dt)
                _save(_chunk_path(out, i), legs=np.arange(lo, hi), **stats._asdict())
            if j > 0:
                _piece_path(out, i, j - 1).unlink(missing_ok=True)
            bar.update()
            if after_write is not None:
                after_write(i, j)
    bar.close()
    return read_stats(out, n_chunks), {"compile_s": compile_s, "run_s": run_s, "plant_steps": steps}


def _pct(x, qs):
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    return {f"p{q}": (float(np.percentile(x, q)) if x.size else None) for q in qs}


def summarise(stats: LegStats, config: MonteCarloConfig, settings: LoopSettings, timing: dict,
              versions: dict) -> dict:
    """The summary.json dictionary; diverged legs are counted apart and left out of the statistics."""
    ok = ~stats.diverged
    conv = stats.convergence_time[ok]
    final = stats.final_rel_error[ok]
    return {
        "config": config.to_json(),
        "settings": _settings_json(settings),
        "legs": int(config.legs),
        "converged_fraction": float(np.mean(np.isfinite(conv))) if ok.any() else 0.0,
        "convergence_time_s": _pct(conv, (5, 50, 95)),
        "final_rel_error": {**_pct(final, (5, 50, 95)), "max": float(np.max(final)) if final.size else None},
        "final_rel_error_per_param": {
            "p50": np.median(stats.final_error_per_param[ok], axis=0).tolist() if ok.any() else None,
            "p95": np.percentile(stats.final_error_per_param[ok], 95, axis=0).tolist() if ok.any() else None},
        "tracking_rms": _pct(stats.tracking_rms[ok], (50, 95)),
        "nonphysical": {"legs_fraction": float(np.mean(stats.nonphysical_fraction[ok] > 0)) if ok.any() else None,
                        "steps_fraction": float(np.mean(stats.nonphysical_fraction[ok])) if ok.any() else None},
        "diverged": int(np.sum(stats.diverged)),
        "plant_steps_per_s": timing["plant_steps"] / timing["run_s"] if timing["run_s"] > 0 else None,
        "compile_s": timing["compile_s"],
        "run_s": timing["run_s"],
        "devices": [f"{d.platform}:{d.device_kind}" for d in jax.devices()],
        "dtype": config.dtype,
        "seed": config.seed,
        "versions": versions,
    }


def plot_summary(stats: LegStats, config: MonteCarloConfig, out: Path) -> None:
    """Histogram of final errors, CDF of convergence time, p5-p50-p95 error bands over time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = ~stats.diverged
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    final = stats.final_rel_error[ok]
    final = final[np.isfinite(final) & (final > 0)]
    if final.size:
        axes[0].hist(np.log10(final), bins=40)
    axes[0].axvline(np.log10(config.tol), color="k", ls="--", label=f"tol {config.tol:g}")
    axes[0].set(xlabel="log10 final relative error", ylabel="legs", title="Final parameter error")
    axes[0].legend()
    conv = np.sort(stats.convergence_time[ok])
    axes[1].step(conv, np.arange(1, conv.size + 1) / max(1, ok.sum()), where="post")
    axes[1].set(xlabel="convergence time (s)", ylabel="fraction of legs", ylim=(0, 1.02),
                title="CDF of convergence time")
    t = np.arange(stats.rel_error.shape[1]) * config.loop.control_dt * ERROR_STRIDE
    bands = np.percentile(stats.rel_error[ok], [5, 50, 95], axis=0) if ok.any() else np.zeros((3, t.size))
    axes[2].fill_between(t, bands[0], bands[2], alpha=0.3, label="p5-p95")
    axes[2].semilogy(t, bands[1], label="median")
    axes[2].axhline(config.tol, color="k", ls="--")
    axes[2].set(xlabel="t (s)", ylabel="relative parameter error", title="Error over time")
    axes[2].legend()
    fig.tight_layout()
    write_atomic(out / "montecarlo.png", lambda f: fig.savefig(f, format="png", dpi=100))
    plt.close(fig)
