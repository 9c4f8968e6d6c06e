"""Where the GPU's time goes in the Pallas loop: each kernel's time from JAX's profiler, per strategy.

    python benchmarks/kernel_times.py --legs 65536 --steps 50            # a GPU: every strategy
    python benchmarks/kernel_times.py --only "ideal, com + rls-sqrt" --max-ops 1000 4000

For each strategy (``kernel_cost.py``'s: the ideal scenario and the sensitivity study's strategy
cells), ``jaxleg.kernels.rollout_legs`` runs --steps control steps on --legs legs, compiled and run once
before a second run is traced with ``jax.profiler``. The trace's device events (CUDA kernels and
copies, on the GPU's streams) give per control step: the wall time, the time the GPU was busy
(the union of its events), the Pallas kernels' time, XLA's other kernels' time (the glue between
the Pallas calls: the noise's draws, the scan), the launches, and the longest kernels by name (the
Pallas kernels are ``leg_map_<n>``, the n-th of a control step). A wall time well above the busy
time means the loop waits on launches, not on arithmetic or memory.
No NVIDIA profiler is needed (Nsight Systems is not on the device machines).
"""

import argparse
import gzip
import json
import pathlib
import tempfile
import time

import jax
import numpy as np

from jaxleg._defaults import PALLAS_BLOCK
from jaxleg._kernel import _leg_map

from _common import banner
from kernel_cost import strategies, strategy_run


def device_events(trace: dict) -> list[dict]:
    """The complete ("X") events of trace (Chrome trace JSON) on processes named after a GPU device."""
    gpus = {e["pid"] for e in trace.get("traceEvents", []) if e.get("ph") == "M" and e.get("name") == "process_name"
            and "/device:GPU" in str(e.get("args", {}).get("name", ""))}
    return [e for e in trace.get("traceEvents", []) if e.get("ph") == "X" and e.get("pid") in gpus and "dur" in e]


def busy_us(events: list[dict]) -> float:
    """Length of the union of the events' [ts, ts + dur) intervals, in the trace's unit (microseconds)."""
    total, end = 0.0, -np.inf
    for start, stop in sorted((e["ts"], e["ts"] + e["dur"]) for e in events):
        if stop > end:
            total += stop - max(start, end)
            end = stop
    return total


def summarise(events: list[dict], pallas_names: set, steps: int, wall_s: float) -> dict:
    """Per control step: wall, busy, Pallas and other kernels' time (us), launches; the top kernels by time."""
    by_name = {}
    for e in events:
        by_name.setdefault(e["name"], []).append(e["dur"])
    pallas = sum(sum(d) for n, d in by_name.items() if any(p in n for p in pallas_names))
    total = sum(sum(d) for d in by_name.values())
    top = sorted(by_name.items(), key=lambda kv: -sum(kv[1]))[:8]
    return dict(wall_us=1e6 * wall_s / steps, busy_us=busy_us(events) / steps, pallas_us=pallas / steps,
                other_us=(total - pallas) / steps, launches=len(events) / steps,
                top=[(n[:60], sum(d) / steps, len(d) / steps) for n, d in top])


def traced_run(run, state) -> tuple[float, dict]:
    """(wall s, the profiler's Chrome trace) of one run(state) after a warm-up run."""
    jax.block_until_ready(run(state))
    with tempfile.TemporaryDirectory() as folder:
        with jax.profiler.trace(folder):
            start = time.perf_counter()
            jax.block_until_ready(run(state))
            wall = time.perf_counter() - start
        path, = pathlib.Path(folder).glob("plugins/profile/*/*.trace.json.gz")
        with gzip.open(path) as f:
            return wall, json.load(f)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--legs", type=int, default=65536)
    parser.add_argument("--steps", type=int, default=50, help="control steps a run (10 plant steps each)")
    parser.add_argument("--max-ops", type=int, nargs="+", default=[_leg_map.KERNEL_OPS])
    parser.add_argument("--only", nargs="*", default=None, help="these strategies alone, by their names")
    parser.add_argument("--out", default=None, help="write the summaries as JSON here")
    args = parser.parse_args(argv)
    print(banner("float32"))
    interpret = jax.default_backend() == "cpu"
    results = []
    for name, (loop, reference, settings) in strategies().items():
        if args.only and name not in args.only:
            continue
        for max_ops in args.max_ops:
            rollout, state = strategy_run(loop, reference, settings, args.legs, args.steps, block=PALLAS_BLOCK,
                                          interpret=interpret, max_ops=max_ops)
            run = jax.jit(lambda st: rollout(st)[0])
            start = time.perf_counter()
            compiled = run.lower(state).compile()
            compile_s = time.perf_counter() - start
            wall, trace = traced_run(compiled, state)
            events = device_events(trace)
            row = summarise(events, {"leg_map"}, args.steps, wall)
            row.update(strategy=name, max_ops=max_ops, legs=args.legs, compile_s=compile_s,
                       steps_per_s=args.legs * args.steps * loop.substeps / wall)
            results.append(row)
            print(f"\n{name}, max_ops {max_ops}, {args.legs} legs, {args.steps} control steps: compile {compile_s:.1f} s, "
                  f"{row['steps_per_s']:.3g} leg plant steps/s (traced run)")
            print(f"  a control step: wall {row['wall_us']:.0f} us, GPU busy {row['busy_us']:.0f} us "
                  f"({100 * row['busy_us'] / row['wall_us']:.0f} %), Pallas kernels {row['pallas_us']:.0f} us, "
                  f"other kernels {row['other_us']:.0f} us, {row['launches']:.1f} launches")
            for kernel, us, count in row["top"]:
                print(f"    {us:9.1f} us  x{count:5.1f}  {kernel}")
            if not events:
                print("  (no GPU events in the trace: on a CPU only the wall time is measured)")
    if args.out:
        pathlib.Path(args.out).write_text(json.dumps({"banner": banner("float32"), "rows": results}, indent=2))


if __name__ == "__main__":
    main()
