"""Monte Carlo scaling over the devices of one host: the same run on 1, 2, ... devices, one command.

    python benchmarks/scaling.py --devices 1 2 --out runs/scaling --legs 65536 --duration 10 \\
        --dtype float32 --kernel pallas --scenario ideal                  # a host with two GPUs
    python benchmarks/scaling.py --devices 1 2 --legs 1024 --duration 1  # this CPU, one device per core

Every other option is ``python -m jaxleg montecarlo``'s. JAX fixes its devices when it starts, so
each device count runs the Monte Carlo command in a process of its own: on a GPU host with
CUDA_VISIBLE_DEVICES set to the first N GPUs, on a CPU with JAX_NUM_CPU_DEVICES=N. All counts use
the same chunk and the same block (legs per device program; default chunk / the largest count),
so every leg is computed by the same program and the per-leg statistics should be identical.
The one known exception: float32 on a CPU with jax 0.10's compile options, where one device and
several agree only to float32 rounding (see jaxleg/_monte_carlo.py); the exit status is then 1.

Prints, for each count, leg plant steps per second, compile and run seconds, the scaling against
the first count, and whether every per-leg statistic equals the first count's bit for bit; writes
OUT/devices_N/ (each run's folder, see monte_carlo.py) and OUT/scaling.json.
"""

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from jaxleg import _cli, _defaults
from jaxleg._io import write_atomic
from jaxleg._monte_carlo import read_stats

PROBE = "import jax; print(jax.default_backend(), jax.device_count())"


def _env(platform: str, count: int) -> dict:
    """The environment of a run on the first count devices (of those already visible, on a GPU host)."""
    if platform == "cpu":
        return {**os.environ, "JAX_NUM_CPU_DEVICES": str(count)}
    visible = os.environ.get("CUDA_VISIBLE_DEVICES")
    ids = visible.split(",") if visible else [str(n) for n in range(count)]
    return {**os.environ, "CUDA_VISIBLE_DEVICES": ",".join(ids[:count])}


def _difference(a: dict, b: dict) -> str:
    """'identical' when every field matches bit for bit (NaN where NaN), else the largest difference."""
    gaps = {f: np.nanmax(np.abs(a[f].astype(float) - b[f].astype(float)), initial=0.0)
            for f in a if not np.array_equal(a[f], b[f], equal_nan=True)}
    if not gaps:
        return "identical"
    worst = max(gaps, key=gaps.get)
    return f"differs: {len(gaps)} fields, largest {worst} by {gaps[worst]:.3g}"


def _cli_value(x) -> str:
    return "never" if x is None else f"{x:.3g}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--devices", type=int, nargs="+", default=[1, 2], help="device counts, the first the baseline")
    parser.add_argument("--out", type=Path, default=Path("runs/scaling"))
    args, rest = parser.parse_known_args(argv)
    if any(n < 1 for n in args.devices) or len(set(args.devices)) < len(args.devices):
        parser.error(f"argument --devices: {args.devices}; expected distinct positive counts")
    mc = _cli._parser().parse_args(["montecarlo", *rest])  # refuses a bad option as the command does
    platform, available = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                                         check=True).stdout.split()
    most = max(args.devices)
    if platform != "cpu" and most > int(available):
        parser.error(f"argument --devices: {most} {platform} devices asked for; this host has {available}")
    chunk = mc.chunk or _defaults.auto_chunk(mc.legs, platform, most)
    if not mc.block and chunk % most:
        parser.error(f"argument --chunk: {chunk} legs per chunk; expected a multiple of {most} (or give --block)")
    block = mc.block or chunk // most
    folders = {n: args.out / f"devices_{n}" for n in args.devices}
    for folder in folders.values():
        if folder.exists():
            parser.error(f"argument --out: {folder} exists; expected a new folder (a resumed run has no timing)")

    rows = []
    for n in args.devices:
        print(f"--- {n} {platform} device(s): python -m jaxleg montecarlo", *rest, flush=True)
        command = [sys.executable, "-m", "jaxleg", "montecarlo", *rest, "--chunk", str(chunk), "--block", str(block),
                   "--out", str(folders[n])]
        done = subprocess.run(command, env=_env(platform, n))
        if done.returncode:
            print(f"scaling: the run on {n} device(s) failed (status {done.returncode})", file=sys.stderr)
            return done.returncode
        summary = json.loads((folders[n] / "summary.json").read_text())
        rows.append({"devices": n, "device_names": summary["devices"],
                     "plant_steps_per_s": summary["plant_steps_per_s"],
                     "compile_s": summary["compile_s"], "run_s": summary["run_s"],
                     "converged_fraction": summary["converged_fraction"],
                     "final_rel_error_p50": summary["final_rel_error"]["p50"], "diverged": summary["diverged"]})
    n_chunks = -(-mc.legs // chunk)
    stats = {n: read_stats(folder, n_chunks)._asdict() for n, folder in folders.items()}
    for row in rows:
        row["scaling"] = row["plant_steps_per_s"] / rows[0]["plant_steps_per_s"]
        row["statistics"] = ("baseline" if row is rows[0] else
                             _difference(stats[args.devices[0]], stats[row["devices"]]))

    print(f"\n{mc.legs} legs, chunk {chunk}, block {block}, kernel {mc.kernel}, {mc.dtype}, seed {mc.seed}; "
          f"{rows[0]['device_names'][0]}; versions {json.dumps(summary['versions'])}")
    print(f"{'devices':>7} {'leg steps/s':>12} {'compile s':>10} {'run s':>8} {'scaling':>8} {'converged':>9} "
          f"{'p50 error':>10}  statistics against {args.devices[0]} device(s)")
    for r in rows:
        print(f"{r['devices']:>7} {r['plant_steps_per_s']:>12.3g} {r['compile_s']:>10.1f} {r['run_s']:>8.2f} "
              f"{r['scaling']:>7.2f}x {r['converged_fraction']:>9.3f} {_cli_value(r['final_rel_error_p50']):>10s}  "
              f"{r['statistics']}")
    result = {"platform": platform, "chunk": chunk, "block": block, "options": rest, "versions": summary["versions"],
              "rows": rows}
    write_atomic(args.out / "scaling.json", lambda f: f.write(json.dumps(result, indent=2).encode()))
    print(f"wrote {args.out / 'scaling.json'}")
    return 0 if all(r["statistics"] in ("baseline", "identical") for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
