"""Monte Carlo scaling over devices and processes: the same run on 1, 2, ... devices (and processes), one command.

    python benchmarks/scaling.py --devices 1 2 --out runs/scaling --legs 65536 --duration 10 \\
        --dtype float32 --kernel pallas --scenario ideal                  # a host with two GPUs
    python benchmarks/scaling.py --devices 1 2 --legs 1024 --duration 1  # this CPU, one device per core
    python benchmarks/scaling.py --processes 1 2 --devices 1 --legs 1024 --duration 1  # two processes, a core each

Every other option is ``python -m jaxleg montecarlo``'s. JAX fixes its devices when it starts, so
each device count runs the Monte Carlo command in a process of its own: on a GPU host with
CUDA_VISIBLE_DEVICES set to the first N GPUs, on a CPU with JAX_NUM_CPU_DEVICES=N. With
``--processes P``, each run is P cooperating processes on localhost (``--coordinator``, jax.distributed),
process i on the GPUs i N to (i + 1) N - 1, or on a CPU pinned to as many cores of its own where the
host has P N of them. All runs use the same chunk and the same block (legs per device program;
default chunk / the most devices of a run), so every leg is computed by the same program and the
per-leg statistics should be identical.
The one known exception: float32 on a CPU with jax 0.10's compile options, where one device and
several agree only to float32 rounding (see jaxleg/montecarlo.py); the exit status is then 1.

Prints, for each run, leg plant steps per second, compile and run seconds, the scaling against
the first, and whether every per-leg statistic equals the first's bit for bit; writes
OUT/devices_N/ or OUT/processes_P_devices_N/ (each run's folder) and OUT/scaling.json.
"""

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from jaxleg import cli, _defaults
from jaxleg._io import write_atomic
from jaxleg.montecarlo import read_stats

PROBE = "import jax; print(jax.default_backend(), jax.device_count())"


def _env(platform: str, count: int, first: int = 0) -> dict:
    """The environment of a process on count devices from the first-th on (of those already visible, on a GPU
    host)."""
    if platform == "cpu":
        return {**os.environ, "JAX_NUM_CPU_DEVICES": str(count)}
    visible = os.environ.get("CUDA_VISIBLE_DEVICES")
    ids = visible.split(",") if visible else [str(n) for n in range(first + count)]
    return {**os.environ, "CUDA_VISIBLE_DEVICES": ",".join(ids[first:first + count])}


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


def _free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _launch(command: list, platform: str, processes: int, devices: int, cores: list) -> int:
    """The run as `processes` cooperating processes of `devices` devices each; the first failing status, or 0.

    On a CPU with enough cores, process i is pinned to its own `devices` cores."""
    extra = [[]] if processes == 1 else [
        ["--coordinator", f"localhost:{port}", "--num-processes", str(processes), "--process-id", str(i)]
        for port in [_free_port()] for i in range(processes)]
    pinned = platform == "cpu" and processes * devices <= len(cores)
    procs = []
    for i, more in enumerate(extra):
        mine = set(cores[i * devices:(i + 1) * devices])
        pin = (lambda mine=mine: os.sched_setaffinity(0, mine)) if pinned else None
        procs.append(subprocess.Popen(command + more, env=_env(platform, devices, i * devices), preexec_fn=pin,
                                      stdout=None if i == 0 else subprocess.DEVNULL))
    statuses = [p.wait() for p in procs]
    return next((s for s in statuses if s), 0)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--devices", type=int, nargs="+", default=[1, 2],
                        help="device counts per process, the first the baseline")
    parser.add_argument("--processes", type=int, nargs="+", default=[1],
                        help="process counts (jax.distributed on localhost), each run with every device count")
    parser.add_argument("--out", type=Path, default=Path("runs/scaling"))
    args, rest = parser.parse_known_args(argv)
    for name in ("devices", "processes"):
        counts = getattr(args, name)
        if any(n < 1 for n in counts) or len(set(counts)) < len(counts):
            parser.error(f"argument --{name}: {counts}; expected distinct positive counts")
    mc = cli.parser().parse_args(["montecarlo", *rest])  # refuses a bad option as the command does
    platform, available = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                                         check=True).stdout.split()
    if platform != "cpu" and max(args.devices) * max(args.processes) > int(available):
        parser.error(f"argument --devices: {max(args.devices)} {platform} devices in each of {max(args.processes)} "
                     f"processes asked for; this host has {available}")
    runs = [(p, n) for p in args.processes for n in args.devices]
    most = max(p * n for p, n in runs)
    chunk = mc.chunk or _defaults.auto_chunk(mc.legs, platform, most)
    if not mc.block and chunk % most:
        parser.error(f"argument --chunk: {chunk} legs per chunk; expected a multiple of {most} (or give --block)")
    block = mc.block or chunk // most
    folders = {(p, n): args.out / (f"devices_{n}" if p == 1 else f"processes_{p}_devices_{n}") for p, n in runs}
    for folder in folders.values():
        if folder.exists():
            parser.error(f"argument --out: {folder} exists; expected a new folder (a resumed run has no timing)")

    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else list(range(os.cpu_count() or 1))
    rows = []
    for p, n in runs:
        print(f"--- {p} process(es) of {n} {platform} device(s): python -m jaxleg montecarlo", *rest, flush=True)
        command = [sys.executable, "-m", "jaxleg", "montecarlo", *rest, "--chunk", str(chunk), "--block", str(block),
                   "--out", str(folders[p, n])]
        status = _launch(command, platform, p, n, cores)
        if status:
            print(f"scaling: the run of {p} process(es) on {n} device(s) failed (status {status})", file=sys.stderr)
            return status
        summary = json.loads((folders[p, n] / "summary.json").read_text())
        rows.append({"processes": p, "devices": n, "device_names": summary["devices"],
                     "pinned_cores": platform == "cpu" and p * n <= len(cores),
                     "plant_steps_per_s": summary["plant_steps_per_s"],
                     "compile_s": summary["compile_s"], "run_s": summary["run_s"],
                     "converged_fraction": summary["converged_fraction"],
                     "final_rel_error_p50": summary["final_rel_error"]["p50"], "diverged": summary["diverged"]})
    n_chunks = -(-mc.legs // chunk)
    stats = {key: read_stats(folder, n_chunks)._asdict() for key, folder in folders.items()}
    for row in rows:
        row["scaling"] = row["plant_steps_per_s"] / rows[0]["plant_steps_per_s"]
        row["statistics"] = ("baseline" if row is rows[0] else
                             _difference(stats[runs[0]], stats[row["processes"], row["devices"]]))

    print(f"\n{mc.legs} legs, chunk {chunk}, block {block}, kernel {mc.kernel}, {mc.dtype}, seed {mc.seed}; "
          f"{rows[0]['device_names'][0]}; versions {json.dumps(summary['versions'])}")
    print(f"{'processes':>9} {'devices':>7} {'leg steps/s':>12} {'compile s':>10} {'run s':>8} {'scaling':>8} "
          f"{'converged':>9} {'p50 error':>10}  statistics against the first row")
    for r in rows:
        print(f"{r['processes']:>9} {r['devices']:>7} {r['plant_steps_per_s']:>12.3g} {r['compile_s']:>10.1f} "
              f"{r['run_s']:>8.2f} {r['scaling']:>7.2f}x {r['converged_fraction']:>9.3f} "
              f"{_cli_value(r['final_rel_error_p50']):>10s}  {r['statistics']}")
    result = {"platform": platform, "chunk": chunk, "block": block, "options": rest, "versions": summary["versions"],
              "rows": rows}
    write_atomic(args.out / "scaling.json", lambda f: f.write(json.dumps(result, indent=2).encode()))
    print(f"wrote {args.out / 'scaling.json'}")
    return 0 if all(r["statistics"] in ("baseline", "identical") for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
