"""XLA's older CPU fusion emitters (``jaxleg.compiler_options()``) against XLA's defaults on a batched control period.

    python benchmarks/emitters.py                      # the leg and the Panda, 1 024 arms, float32, this CPU
    python benchmarks/emitters.py --robot leg --arms 256
    python benchmarks/emitters.py --robot --simulate   # only the one-leg rollout's compile, each way

One process, every CPU device (``JAX_NUM_CPU_DEVICES``, default one per core), the arms split over them
(``shard_map``) and vmapped: one control period of the loop's parts, 10 RK4 plant steps of 1 ms, the regressor
of the model's parameters (the leg's CoM model, a robot's base parameters), the model's torque and the square-root
RLS update, compiled once with each set of options; then calls of the two programs interleaved (--calls each).
Prints and writes (--out, JSON) each program's compile time and its wall time an arm plant step (min, p25, median),
with the device, versions and dtype. --simulate adds the XLA compile of ``simulate``'s program (one default leg,
10 s of ``rollout``, lowered once) each way. The Monte Carlo's batched programs compile with XLA's defaults,
``simulate`` with ``compiler_options()``: this is the measurement behind that choice.
"""

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("JAX_NUM_CPU_DEVICES", str(len(os.sched_getaffinity(0))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _common import banner  # noqa: E402
from robot_parts import _panda  # noqa: E402

import jaxleg  # noqa: E402
from jaxleg import _controllers, _estimators, _plant, _tree  # noqa: E402


def period_program(robot_name: str, arms: int, options: dict):
    """(compiled period, its arguments, compile s) for arms of the leg ("leg") or a robot's file, float32."""
    dtype = jnp.float32
    leg = robot_name == "leg"
    robot = jaxleg.Robot.leg() if leg else jaxleg.Robot.from_file(robot_name)
    q, qd, qdd = _tree.random_states(robot, jax.random.key(0), arms, dtype)
    if leg:
        p, params = jax.tree.map(lambda x: x.astype(dtype), jaxleg.LegParams.default()), "com"
        batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (arms,) + x.shape) + 0, p)
    else:
        p, params = robot.params(dtype), "base"
        batch = jaxleg.robot.RobotParams(robot, jnp.broadcast_to(p.pi, (arms,) + p.pi.shape) + 0)
    model, theta = _controllers.make_model(params, p), _controllers.nominal_theta(params, p)
    state = jax.vmap(lambda _: _estimators.rls_sqrt(p0=1e6).init(theta))(jnp.arange(arms))

    def period(a, q, qd, tau, s):
        for _ in range(10):
            q, qd = _plant.plant_step(a, q, qd, tau, 1e-3)[:2]
        y = _controllers.regressor(model, q, qd, jnp.zeros_like(tau))
        t = _controllers.model_torque(model, s.theta_hat, q, qd, jnp.zeros_like(tau))
        return q, qd, _estimators._sqrt_update(s, y, t, 1.0, 1.0, jnp.inf)

    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("arms",))
    args = (batch, 0.3 * q, qd, 0.1 * qdd, state)
    spec = jax.tree.map(lambda _: jax.sharding.PartitionSpec("arms"), args)
    program = jax.shard_map(jax.vmap(period), mesh=mesh, in_specs=spec, out_specs=spec[1:3] + (spec[4],),
                            check_vma=False)
    start = time.perf_counter()
    compiled = jax.jit(program).lower(*args).compile(options)
    return compiled, args, time.perf_counter() - start


def compare(robot_name: str, arms: int, calls: int) -> dict:
    runs = {}
    for name, options in (("compiler_options()", jaxleg.compiler_options()), ("XLA defaults", {})):
        compiled, args, compile_s = period_program(robot_name, arms, options)
        jax.block_until_ready(compiled(*args))
        runs[name] = dict(options=options, compile_s=compile_s, program=compiled, args=args, times=[])
    for _ in range(calls):
        for run in runs.values():
            start = time.perf_counter()
            jax.block_until_ready(run["program"](*run["args"]))
            run["times"].append(time.perf_counter() - start)
    out = {}
    for name, run in runs.items():
        us = np.array(run["times"]) / (arms * 10) * 1e6
        out[name] = dict(options=run["options"], compile_s=run["compile_s"], us_min=float(us.min()),
                         us_p25=float(np.percentile(us, 25)), us_median=float(np.median(us)))
        print(f"  {name:20s} compile {run['compile_s']:5.1f} s, an arm plant step {out[name]['us_min']:.3f} / "
              f"{out[name]['us_p25']:.3f} / {out[name]['us_median']:.3f} us (min / p25 / median of {calls})")
    return out


def simulate_compile(repeat: int = 1) -> dict:
    """XLA compile s of the one-leg 10 s rollout (``simulate``'s program) with each set of options, lowered once."""
    p = jaxleg.LegParams.default()
    lowered = jaxleg.rollout.lower(jaxleg.LoopConfig(), p.replace(com=p.com * 1.1), p, jaxleg.default_multisine(),
                                   jaxleg.LoopSettings.default(), jax.random.key(0))
    out = {}
    for _ in range(repeat):
        for name, options in (("compiler_options()", jaxleg.compiler_options()), ("XLA defaults", {})):
            start = time.perf_counter()
            lowered.compile(options)
            out.setdefault(name, []).append(time.perf_counter() - start)
    for name, times in out.items():
        print(f"  simulate's rollout, {name:20s} XLA compile {', '.join(f'{t:.1f}' for t in times)} s")
    return out


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", nargs="*", default=["leg", "panda"], help="'leg', 'panda' or MJCF/URDF files")
    parser.add_argument("--simulate", action="store_true", help="also the one-leg rollout's compile, each way")
    parser.add_argument("--arms", type=int, default=1024)
    parser.add_argument("--calls", type=int, default=30)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.arms < 1 or args.calls < 1 or args.arms % len(jax.devices()):
        parser.error(f"--arms {args.arms}, --calls {args.calls}: expected positive, --arms a multiple of the "
                     f"{len(jax.devices())} devices")
    result = {"banner": banner("float32"), "devices": len(jax.devices()), "arms": args.arms, "calls": args.calls,
              "robots": {}}
    print(result["banner"])
    for name in args.robot:
        print(f"{name}: {args.arms} arms on {len(jax.devices())} devices, a control period")
        result["robots"][name] = compare(_panda() if name == "panda" else name, args.arms, args.calls)
    if args.simulate:
        result["simulate_compile_s"] = simulate_compile()
    if args.out:
        args.out.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
