"""A robot's arms on native MuJoCo Warp: the `mjwarp open` row of throughput.py for any robot (issue 42).

    python benchmarks/robot_mjwarp.py --robot panda.urdf --arms 16384 --duration 2   # a GPU host
    python benchmarks/robot_mjwarp.py --robot panda.urdf --arms 4 --duration 0.05    # a check on a CPU

The arms are those of ``python -m jaxleg montecarlo --robot PATH --legs N --seed S --dtype float32`` in the realistic
scenario (CoM +-20 %, masses +-10 %, inertias +-20 %: the same draws), one MJWarp world each with its own inertials and
derived constants. Each 10 ms hold applies a PD torque toward the robot's default excitation (the CTC gains times
each joint's effective inertia 1/(M^-1)_ii) plus the nominal gravity torque (`_mjwarp.hold_law`), then 10 RK4
steps of 1 ms; on a GPU one period
is a CUDA graph. Prints arm plant steps per second (arms x control steps x substeps / wall s), the setup time, how
many arms stayed finite and the largest gap to MuJoCo C (float64) on the first 4 arms, with the device, versions
and dtype (float32: MJWarp's); --out writes them as JSON. Needs warp-lang (``pip install "mujoco-mjx[warp]"``).
"""

import argparse
import json
import sys
from importlib.metadata import version

import jax
import jax.numpy as jnp

import jaxleg
from jaxleg import scenarios

import _mjwarp

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--robot", required=True, help="URDF or MJCF file")
parser.add_argument("--arms", type=int, default=1024)
parser.add_argument("--duration", type=float, default=2.0, help="simulated s")
parser.add_argument("--seed", type=int, default=0, help="the Monte Carlo's --seed: the same arms")
parser.add_argument("--repeat", type=int, default=1)
parser.add_argument("--out", default=None, help="write the figures as JSON here")
args = parser.parse_args()

if args.arms < 1 or args.duration <= 0 or args.repeat < 1:
    parser.error(f"--arms {args.arms}, --duration {args.duration}, --repeat {args.repeat}: expected positive values")
if _mjwarp.wp is None:
    sys.exit("robot_mjwarp.py needs warp-lang: pip install 'mujoco-mjx[warp]' (warp-lang 1.20.0 for mujoco-mjx 4.2.0)")
robot = jaxleg.Robot.from_file(args.robot)
p_nom = robot.params(jnp.float32)  # the float32 Monte Carlo's nominal arm, so its draws
realistic = scenarios.scenario("realistic")
config = jaxleg.LoopConfig(params="base", n_steps=int(round(args.duration / jaxleg.LoopConfig().control_dt)))
arms = jaxleg.perturb(jax.random.key(args.seed), p_nom, args.arms, com_spread=0.2,
                      mass_spread=realistic.mass_spread, inertia_spread=realistic.inertia_spread)
ref = jaxleg.robot.default_excitation(robot, dtype=jnp.float32)
gains = jaxleg.LoopSettings.default(jnp.float32, joints=robot.nv).gains
device = jax.devices()[0]
banner = (f"device: {device.platform} {device.device_kind}, MJWarp on {_mjwarp.wp.get_device()}, dtype: float32, "
          f"jax {jax.__version__}, mujoco {version('mujoco')}, mujoco-mjx {version('mujoco-mjx')}, "
          f"warp-lang {version('warp-lang')}")
print(banner)
found = _mjwarp.open_loop(arms, p_nom, ref, gains, config, args.repeat)
steps = args.arms * config.n_steps * config.substeps / found["run_s"]
print(f"mjwarp open  {robot.name}, {args.arms} arms ({robot.nv} joints), {args.duration:g} s: {steps:.3g} arm plant "
      f"steps/s, setup {found['setup_s']:.1f} s, run {found['run_s']:.2f} s, {found['finite']}/{args.arms} finite, "
      f"max |q - MuJoCo C's| at the end, first {min(4, args.arms)} arms: {found['c_gap_rad']:.2g}")
if args.out:
    with open(args.out, "w") as f:
        json.dump(dict(banner=banner, robot=robot.name, arms=args.arms, duration_s=args.duration, seed=args.seed,
                       steps_per_s=steps, **found), f, indent=1)
