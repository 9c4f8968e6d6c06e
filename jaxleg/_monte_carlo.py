"""Monte Carlo over perturbed legs: the rollout vmapped and sharded, in resumable chunks.

Each chunk of legs runs as one jitted, vmapped ``rollout`` with the legs axis
sharded over all ``jax.devices()``; its per-leg statistics are written to
``DIR/chunk_XXXXX.npz`` atomically (temporary file, then rename), so an
interrupted run loses at most the chunk in flight, and a rerun with the same
folder and configuration skips the chunks already there. ``DIR/config.json``
pins the configuration: a folder written under another one is refused.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg import _closed_loop, _perturb
from jaxleg._closed_loop import LoopConfig, LoopSettings
from jaxleg._io import write_atomic
from jaxleg._params import LegParams


ERROR_STRIDE = 10  # control steps between the stored samples of the error history (0.1 s at 100 Hz)


class LegStats(NamedTuple):
    """Per-leg statistics of one rollout (leading axis: legs)."""

    rel_error: jax.Array  # (K / ERROR_STRIDE,) relative error on the identifiable combinations, every 0.1 s
    final_error_per_param: jax.Array  # (n,) |theta_hat - theta| / |theta| per parameter at the end
    final_rel_error: jax.Array  # ()
    convergence_time: jax.Array  # () s; inf if the error does not stay below tol to the end
    tracking_rms: jax.Array  # () rad over the last 2 s
    diverged: jax.Array  # () bool


def leg_stats(log: _closed_loop.Log, tol, control_dt: float) -> LegStats:
    """Statistics of one leg's Log; convergence is the first time rel_error < tol holds to the end."""
    below = log.rel_error < tol
    k = below.shape[0]
    last_above = k - 1 - jnp.argmax(~below[::-1])  # index of the last step at or above tol
    first_ok = jnp.where(jnp.all(below), 0, last_above + 1)
    conv = jnp.where(below[-1] & ~log.diverged[-1], first_ok * control_dt, jnp.inf)
    last = min(k, int(round(2.0 / control_dt)))
    err = log.q[-last:] - log.q_ref[-last:]
    theta, theta_hat = log.theta_true[-1], log.theta_hat[-1]
    per_param = jnp.abs(theta_hat - theta) / jnp.maximum(jnp.abs(theta), jnp.finfo(theta.dtype).tiny)
    return LegStats(log.rel_error[::ERROR_STRIDE], per_param, log.rel_error[-1], conv.astype(log.rel_error.dtype),
                    jnp.sqrt(jnp.mean(err**2)), log.diverged[-1])


class MonteCarloConfig(NamedTuple):
    """Everything that defines a Monte Carlo result (stored in DIR/config.json)."""

    loop: LoopConfig
    trajectory: str  # "multisine" or "quintic"
    legs: int
    spread: float  # CoM-distance spread (uniform, +-spread)
    forgetting: float
    tol: float
    chunk: int
    dtype: str
    seed: int

    def to_json(self) -> dict:
        return {**self._asdict(), "loop": self.loop._asdict()}


def _chunk_fn(config: MonteCarloConfig, p_nom, reference, settings, mjx_model):
    loop = config.loop
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("legs",))
    legs_sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("legs"))

    def run(p_true, key):
        log = _closed_loop.rollout(loop, p_true, p_nom, reference, settings, key, None, mjx_model)
        return leg_stats(log, config.tol, loop.control_dt)

    batched = jax.jit(jax.vmap(run, in_axes=(0, None)))
    return batched, legs_sharding


def _check_folder(out: Path, config: MonteCarloConfig) -> None:
    out.mkdir(parents=True, exist_ok=True)
    pinned = out / "config.json"
    wanted = config.to_json()
    if pinned.exists():
        found = json.loads(pinned.read_text())
        if found != json.loads(json.dumps(wanted)):
            diff = sorted(k for k in set(found) | set(wanted) if found.get(k) != json.loads(json.dumps(wanted)).get(k))
            raise ValueError(f"{out} holds a Monte Carlo run with another configuration (differs in {diff}); "
                             "use a new --out folder or delete this one")
    else:
        write_atomic(pinned, lambda f: f.write(json.dumps(wanted, indent=2).encode()))


def run_monte_carlo(config: MonteCarloConfig, p_nom: LegParams, reference, settings: LoopSettings,
                    out: Path, *, progress: bool = True, after_chunk: Callable[[int], None] | None = None):
    """Run (or resume) the Monte Carlo in folder ``out``; returns (stats of all legs, timing dict).

    ``after_chunk(i)`` is called after chunk i is written (tests use it to interrupt a run).
    """
    from tqdm.auto import tqdm

    out = Path(out)
    _check_folder(out, config)
    legs_all = _perturb.perturb(jax.random.key(config.seed), p_nom, config.legs, com_spread=config.spread)
    noise_key = jax.random.fold_in(jax.random.key(config.seed), 1)
    mjx_model = _closed_loop.mjx_base_model(p_nom, config.loop) if config.loop.plant == "mjx" else None
    batched, sharding = _chunk_fn(config, p_nom, reference, settings, mjx_model)
    n_chunks = -(-config.legs // config.chunk)
    compile_s, run_s, steps = 0.0, 0.0, 0
    compiled = {}
    for i in tqdm(range(n_chunks), desc="legs chunks", disable=not progress):
        path = out / f"chunk_{i:05d}.npz"
        if path.exists():
            continue
        lo, hi = i * config.chunk, min(config.legs, (i + 1) * config.chunk)
        size = hi - lo
        padded = -(-size // jax.device_count()) * jax.device_count()  # shardable: pad with copies of the last leg
        idx = np.minimum(np.arange(lo, lo + padded), hi - 1)
        legs = jax.device_put(jax.tree.map(lambda x: x[idx], legs_all), sharding)
        if padded not in compiled:
            start = time.perf_counter()
            compiled[padded] = batched.lower(legs, noise_key).compile()
            compile_s += time.perf_counter() - start
        start = time.perf_counter()
        stats = jax.block_until_ready(compiled[padded](legs, noise_key))
        run_s += time.perf_counter() - start
        steps += size * config.loop.n_steps * config.loop.substeps
        arrays = {k: np.asarray(v)[:size] for k, v in stats._asdict().items()}
        write_atomic(path, lambda f: np.savez(f, legs=np.arange(lo, hi), **arrays))
        if after_chunk is not None:
            after_chunk(i)
    chunks = [np.load(out / f"chunk_{i:05d}.npz") for i in range(n_chunks)]
    stats = LegStats(**{k: np.concatenate([c[k] for c in chunks]) for k in LegStats._fields})
    return stats, {"compile_s": compile_s, "run_s": run_s, "plant_steps": steps}


def _pct(x, qs):
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    return {f"p{q}": (float(np.percentile(x, q)) if x.size else None) for q in qs}


def summarise(stats: LegStats, config: MonteCarloConfig, timing: dict, versions: dict) -> dict:
    """The summary.json dictionary; diverged legs are counted apart and left out of the statistics."""
    ok = ~stats.diverged
    conv = stats.convergence_time[ok]
    final = stats.final_rel_error[ok]
    return {
        "config": config.to_json(),
        "legs": int(config.legs),
        "converged_fraction": float(np.mean(np.isfinite(conv))) if ok.any() else 0.0,
        "convergence_time_s": _pct(conv, (5, 50, 95)),
        "final_rel_error": {**_pct(final, (5, 50, 95)), "max": float(np.max(final)) if final.size else None},
        "final_rel_error_per_param": {
            "p50": np.median(stats.final_error_per_param[ok], axis=0).tolist() if ok.any() else None,
            "p95": np.percentile(stats.final_error_per_param[ok], 95, axis=0).tolist() if ok.any() else None},
        "tracking_rms": _pct(stats.tracking_rms[ok], (50, 95)),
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
