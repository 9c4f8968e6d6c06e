"""The Monte Carlo command on its defaults against MuJoCo C's threaded rollout, on this machine, one run.

    python benchmarks/laptop.py                       # 1 024 legs, 2 s, float32: the issue-18 target (>= 3x)
    python benchmarks/laptop.py --legs 256 --duration 1

First ``python -m jaxleg montecarlo --legs N --duration D --dtype float32`` runs as a user runs it
(a subprocess, nothing set: its own CPU split and chunk), then ``mujoco.rollout`` rolls the same
legs (the command's perturbation, per-leg models) open loop for the same simulated time with RK4
at 1 ms, one thread per core, holding each leg's gravity torque at the start. Both rates are leg
plant steps per second of wall time (legs x 1 ms steps / s; the command's excludes its compile).
Prints the device, versions, dtype, the command's layout and the ratio; writes OUT/laptop.json.
"""

import argparse
import importlib.metadata as md
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _rollout_rate(summary: dict, legs: int, duration: float, threads: int, repeat: int) -> tuple[float, int]:
    """mujoco.rollout's leg plant steps/s (best of repeat) on the command's legs, and how many stayed finite."""
    import jax
    import mujoco
    from mujoco import rollout

    import jaxleg
    config, population = summary["config"], summary["config"]["population"]
    p_nom = jaxleg.LegParams.default()
    legs_p = jaxleg.perturb(jax.random.key(population["seed"]), p_nom, legs, com_spread=population["spread"],
                            mass_spread=population["mass_spread"], inertia_spread=population["inertia_spread"],
                            distribution=population["distribution"])
    plant_dt = config["loop"]["control_dt"] / config["loop"]["substeps"]
    one = lambda i: jax.tree.map(lambda x: np.asarray(x[i], np.float64), legs_p)
    models = [mujoco.MjModel.from_xml_string(jaxleg.mjx.to_mjcf(one(i), timestep=plant_dt)) for i in range(legs)]
    data = [mujoco.MjData(models[0]) for _ in range(threads)]
    q0 = np.asarray(jaxleg.default_multisine()(0.0).q, np.float64)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    initial = np.empty((legs, mujoco.mj_stateSize(models[0], spec)))
    for i, model in enumerate(models):
        d = mujoco.MjData(model)
        d.qpos[:] = q0
        mujoco.mj_getState(model, d, initial[i], spec)
    control = np.stack([np.asarray(jaxleg.gravity_torque(one(i), q0))[None] for i in range(legs)])
    steps = int(round(duration / plant_dt))
    rollout.rollout(models[:2], data, initial[:2], control[:2], nstep=10)  # the thread pool warmed
    best = np.inf
    for _ in range(repeat):
        start = time.perf_counter()
        states, _ = rollout.rollout(models, data, initial, control, nstep=steps)
        best = min(best, time.perf_counter() - start)
    return legs * steps / best, int(np.sum(np.all(np.isfinite(states[:, -1]), axis=-1)))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--legs", type=int, default=1024)
    parser.add_argument("--duration", type=float, default=2.0, help="simulated s per leg")
    parser.add_argument("--threads", type=int, default=len(os.sched_getaffinity(0)), help="mujoco.rollout threads")
    parser.add_argument("--repeat", type=int, default=2, help="mujoco.rollout repetitions (the best is kept)")
    parser.add_argument("--out", type=Path, default=Path("runs/laptop"))
    args = parser.parse_args(argv)
    if args.legs < 1:
        parser.error(f"argument --legs: {args.legs}; expected >= 1")
    args.out.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(dir=args.out, prefix="montecarlo_"))  # a fresh folder: no resumed timing
    command = [sys.executable, "-m", "jaxleg", "montecarlo", "--legs", str(args.legs), "--duration",
               f"{args.duration:g}", "--dtype", "float32", "--out", str(folder)]
    print("$", " ".join(command[1:]), flush=True)
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode:
        print(done.stderr[-3000:], file=sys.stderr)
        return done.returncode
    summary = json.loads((folder / "summary.json").read_text())
    ours = summary["plant_steps_per_s"]
    theirs, finite = _rollout_rate(summary, args.legs, args.duration, args.threads, args.repeat)
    versions = {n: md.version(n) for n in ("jax", "jaxlib", "mujoco", "jaxleg")}
    layout = summary["layout"]
    result = {"legs": args.legs, "duration_s": args.duration, "dtype": "float32", "scenario": summary["scenario"],
              "montecarlo_steps_per_s": ours, "montecarlo_compile_s": summary["compile_s"], "layout": layout,
              "rollout_steps_per_s": theirs, "rollout_threads": args.threads, "rollout_finite": finite,
              "ratio": ours / theirs, "cores": len(os.sched_getaffinity(0)), "versions": versions,
              "devices": summary["devices"]}
    (args.out / "laptop.json").write_text(json.dumps(result, indent=2))
    print(f"{result['cores']} cores, versions {versions}, float32, {args.legs} legs, {args.duration:g} s, "
          f"scenario {summary['scenario']}")
    print(f"  montecarlo (defaults: {layout['devices']} {layout['platform']} devices, {layout['devices_from']}; "
          f"chunks of {layout['chunk']}, {layout['block']} legs per device): {ours:.3g} leg plant steps/s "
          f"(compile {summary['compile_s']:.1f} s, not counted)")
    print(f"  mujoco.rollout (RK4, 1 ms, {args.threads} threads, open loop, {finite}/{args.legs} finite): "
          f"{theirs:.3g} leg plant steps/s")
    print(f"  ratio {ours / theirs:.2f}x; wrote {args.out / 'laptop.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
