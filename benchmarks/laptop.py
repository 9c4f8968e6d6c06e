"""The Monte Carlo command on its defaults against MuJoCo C's threaded rollout, on this machine, one run.

    python benchmarks/laptop.py                       # 1 024 legs, 2 s, float32: the issue-18 target (>= 3x)
    python benchmarks/laptop.py --legs 256 --duration 1
    python benchmarks/laptop.py --robot PATH          # a robot's arms (MJCF or URDF), e.g. the Panda: issue 42 (>= 3x)

First ``python -m jaxleg montecarlo --legs N --duration D --dtype float32`` runs as a user runs it
(a subprocess, nothing set: its own CPU split and chunk), then ``mujoco.rollout`` rolls the same
legs (the command's perturbation, per-leg models) open loop for the same simulated time with RK4
at 1 ms, one thread per core, holding each leg's gravity torque at the start. With ``--robot PATH`` both run
that robot's perturbed arms (``jaxleg.robot.robot_mjcf`` of each arm's inertials for MuJoCo), from the
start of its default excitation. Both rates are leg
plant steps per second of wall time (legs x 1 ms steps / s; the command's excludes its compile), each the best of
``--repeat`` (default 2): the command runs that many times, each into a fresh folder (the later ones compile from
its cache), and the rollout that many times on the same models; every run's rate is kept in laptop.json.
Prints the device, versions, dtype, the command's layout, the folder its jaxleg came from and the ratio; writes
OUT/laptop.json.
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


def _arms(summary: dict, legs: int, robot_path) -> tuple[list, list, np.ndarray]:
    """The command's population (its perturbation, float32 as drawn): (MJCF of each, gravity torque at the start
    of each, the start q)."""
    import jax

    import jaxleg
    config, population = summary["config"], summary["config"]["population"]
    plant_dt = config["loop"]["control_dt"] / config["loop"]["substeps"]
    if robot_path is None:
        p_nom, q0 = jaxleg.LegParams.default(), np.asarray(jaxleg.default_multisine()(0.0).q, np.float64)
    else:
        robot = jaxleg.Robot.from_file(robot_path)
        p_nom, q0 = robot.params(np.float32), np.asarray(jaxleg.robot.default_excitation(robot)(0.0).q, np.float64)
    arms = jaxleg.perturb(jax.random.key(population["seed"]), p_nom, legs, com_spread=population["spread"],
                          mass_spread=population["mass_spread"], inertia_spread=population["inertia_spread"],
                          distribution=population["distribution"])
    one = lambda i: jax.tree.map(lambda x: np.asarray(x[i], np.float64), arms)
    if robot_path is None:
        xml = [jaxleg.mjx.to_mjcf(one(i), timestep=plant_dt) for i in range(legs)]
        gravity = [np.asarray(jaxleg.gravity_torque(one(i), q0)) for i in range(legs)]
    else:
        xml = [jaxleg.robot.robot_mjcf(robot, one(i).pi, timestep=plant_dt) for i in range(legs)]
        gravity = [np.asarray(jaxleg.robot.gravity_torque(robot, arms.pi[i], q0.astype(np.float32)), np.float64)
                   for i in range(legs)]
    return xml, gravity, q0


def _rollout_rate(summary: dict, legs: int, duration: float, threads: int, repeat: int,
                  robot_path=None) -> tuple[list, int]:
    """mujoco.rollout's leg plant steps/s of each of repeat runs on the command's legs, and how many stayed finite."""
    import mujoco
    from mujoco import rollout

    config = summary["config"]
    plant_dt = config["loop"]["control_dt"] / config["loop"]["substeps"]
    xml, gravity, q0 = _arms(summary, legs, robot_path)
    models = [mujoco.MjModel.from_xml_string(x) for x in xml]
    data = [mujoco.MjData(models[0]) for _ in range(threads)]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    initial = np.empty((legs, mujoco.mj_stateSize(models[0], spec)))
    for i, model in enumerate(models):
        d = mujoco.MjData(model)
        d.qpos[:] = q0
        mujoco.mj_getState(model, d, initial[i], spec)
    control = np.stack(gravity)[:, None]
    steps = int(round(duration / plant_dt))
    rollout.rollout(models[:2], data, initial[:2], control[:2], nstep=10)  # the thread pool warmed
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        states, _ = rollout.rollout(models, data, initial, control, nstep=steps)
        times.append(time.perf_counter() - start)
    return [legs * steps / t for t in times], int(np.sum(np.all(np.isfinite(states[:, -1]), axis=-1)))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--legs", type=int, default=1024)
    parser.add_argument("--duration", type=float, default=2.0, help="simulated s per leg")
    parser.add_argument("--threads", type=int, default=len(os.sched_getaffinity(0)), help="mujoco.rollout threads")
    parser.add_argument("--repeat", type=int, default=2, help="runs of each side (the best of each is kept)")
    parser.add_argument("--robot", type=Path, default=None, metavar="PATH", help="a robot's MJCF or URDF file")
    parser.add_argument("--out", type=Path, default=Path("runs/laptop"))
    args = parser.parse_args(argv)
    if args.legs < 1:
        parser.error(f"argument --legs: {args.legs}; expected >= 1")
    if args.repeat < 1:
        parser.error(f"argument --repeat: {args.repeat}; expected >= 1")
    if args.robot is not None and not args.robot.is_file():
        parser.error(f"argument --robot: {str(args.robot)!r}: no such file; expected an MJCF or URDF file")
    args.out.mkdir(parents=True, exist_ok=True)
    base = [sys.executable, "-m", "jaxleg", "montecarlo", "--legs", str(args.legs), "--duration",
            f"{args.duration:g}", "--dtype", "float32"]
    base += [] if args.robot is None else ["--robot", str(args.robot)]
    summaries = []
    for _ in range(args.repeat):
        folder = Path(tempfile.mkdtemp(dir=args.out, prefix="montecarlo_"))  # a fresh folder: no resumed timing
        command = base + ["--out", str(folder)]
        print("$", " ".join(command[1:]), flush=True)
        done = subprocess.run(command, capture_output=True, text=True)
        if done.returncode:
            print(done.stderr[-3000:], file=sys.stderr)
            return done.returncode
        summaries.append(json.loads((folder / "summary.json").read_text()))
    runs = [s["plant_steps_per_s"] for s in summaries]
    summary = summaries[int(np.argmax(runs))]
    ours = summary["plant_steps_per_s"]
    rollout_runs, finite = _rollout_rate(summary, args.legs, args.duration, args.threads, args.repeat, args.robot)
    theirs = max(rollout_runs)
    versions = {n: md.version(n) for n in ("jax", "jaxlib", "mujoco", "jaxleg")}
    # the code the command ran: `python -m` puts the working directory ahead of PYTHONPATH
    where = subprocess.run([sys.executable, "-c", "import jaxleg; print(jaxleg.__file__)"], capture_output=True,
                           text=True).stdout.strip()
    layout = summary["layout"]
    result = {"robot": None if args.robot is None else args.robot.name, "legs": args.legs,
              "duration_s": args.duration, "dtype": "float32", "scenario": summary["scenario"],
              "montecarlo_steps_per_s": ours, "montecarlo_runs_steps_per_s": runs,
              "montecarlo_compile_s": summaries[0]["compile_s"], "layout": layout,
              "rollout_steps_per_s": theirs, "rollout_runs_steps_per_s": rollout_runs, "repeat": args.repeat,
              "rollout_threads": args.threads, "rollout_finite": finite,
              "ratio": ours / theirs, "cores": len(os.sched_getaffinity(0)), "versions": versions,
              "devices": summary["devices"], "jaxleg_path": str(Path(where).parent)}
    (args.out / "laptop.json").write_text(json.dumps(result, indent=2))
    what = "the paper's leg" if args.robot is None else f"the robot {args.robot.name}"
    print(f"{result['cores']} cores, versions {versions}, float32, {args.legs} arms of {what}, {args.duration:g} s, "
          f"scenario {summary['scenario']}, jaxleg from {result['jaxleg_path']}")
    print(f"  montecarlo (defaults: {layout['devices']} {layout['platform']} devices, {layout['devices_from']}; "
          f"chunks of {layout['chunk']}, {layout['block']} legs per device): {ours:.3g} leg plant steps/s, the best "
          f"of {', '.join(f'{r:.3g}' for r in runs)} (compile {summaries[0]['compile_s']:.1f} s, not counted)")
    print(f"  mujoco.rollout (RK4, 1 ms, {args.threads} threads, open loop, {finite}/{args.legs} finite): "
          f"{theirs:.3g} leg plant steps/s, the best of {', '.join(f'{r:.3g}' for r in rollout_runs)}")
    print(f"  ratio {ours / theirs:.2f}x; wrote {args.out / 'laptop.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
