"""``jaxleg simulate``: one leg under the adaptive loop."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from jaxleg._io import write_atomic
from jaxleg._robot import joints_of
from jaxleg.cli._build import loop_config, loop_settings, make_reference, robot_run, true_leg
from jaxleg.cli._options import describe, fail, print_deviations, resolve, steps
from jaxleg.cli._runtime import check_memory, check_out, setup_jax


def simulate(args) -> dict:
    resolve(args)
    check_out("simulate", args.out)
    n_steps = steps("simulate", "--duration", args.duration)
    jax = setup_jax(args.dtype)
    import jax.numpy as jnp

    import jaxleg

    dtype = jnp.dtype(args.dtype)
    config = loop_config(jaxleg, args, n_steps)
    if args.robot is None:
        p_nom = jax.tree.map(lambda x: x.astype(dtype), jaxleg.LegParams.default())
        p_true, ref = true_leg(jaxleg, p_nom, args), make_reference(jaxleg, args.trajectory, args.duration, dtype)
    else:
        p_nom, p_true, ref = robot_run(jaxleg, args, dtype)
    joints = joints_of(p_nom)
    try:
        n_params = jaxleg.nominal_theta(args.params, p_nom).shape[0]
    except ValueError as error:
        fail("simulate", "--params", str(error))
    check_memory("simulate", "--duration", n_steps * (10 * joints + joints * n_params) * dtype.itemsize)
    settings = loop_settings(jaxleg, args, dtype, joints, payload_mass=args.payload,
                             payload_time=args.payload_time if args.payload > 0 else np.inf)
    key = jax.random.key(args.seed)
    mjx_model = jaxleg.mjx_base_model(p_nom, config) if args.plant == "mjx" else None
    operands = (p_true, p_nom, ref, settings, key, None, mjx_model)

    start = time.perf_counter()
    compiled = jaxleg.rollout.lower(config, *operands, unroll=args.unroll).compile(jaxleg.compiler_options())
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    log = jax.tree.map(np.asarray, jax.block_until_ready(compiled(*operands)))
    run_s = time.perf_counter() - start

    summary = {
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "scenario": args.scenario,
        **jaxleg.simulate_summary(log, p_true, p_nom, args.params, config.control_dt),
        "compile_s": compile_s,
        "run_s": run_s,
        "plant_steps_per_s": config.n_steps * config.substeps / run_s,
        "versions": jaxleg.versions(),
        "device": str(jax.devices()[0].device_kind),
        "dtype": args.dtype,
    }
    out = args.out
    write_atomic(out / "log.npz", lambda f: np.savez(f, **log._asdict()))
    write_atomic(out / "summary.json", lambda f: f.write(json.dumps(summary, indent=2).encode()))

    from jaxleg import plotting
    names = {"com": list(jaxleg.COM_NAMES), "base": list(jaxleg.BASE_NAMES)}.get(args.params)
    robot = getattr(p_nom, "robot", None)
    plotting.save(plotting.summary_figure(log, None if robot else names, robot.joint_names if robot else None),
                  out / "simulate.png")
    if args.animate:
        plotting.animate(log, jax.tree.map(np.asarray, p_true), out / "leg.gif")

    com_error_mm = summary["com_distance_error_mm"]
    what = "" if robot is None else f"{robot.name} ({robot.nv} joints, {robot.nbody} bodies), "
    print(f"jaxleg simulate: {what}{args.controller} + {args.estimator} ({args.params}, {args.plant} plant"
          f"{', friction columns' if args.friction_columns else ''}), {args.trajectory}, {args.duration:g} s, "
          f"CoM error {args.com_error:+.0%}, {args.dtype} on {summary['device']}")
    print(f"  {describe(args)}")
    print_deviations(args)
    print(f"  final relative parameter error {summary['final_rel_error']:.3e} "
          f"(identifiable {summary['final_rel_error_identifiable']:.3e})")
    if com_error_mm is not None:
        print(f"  CoM distance error             {com_error_mm[0]:.3g} mm (upper), {com_error_mm[1]:.3g} mm (lower)")
    print(f"  tracking RMS over the last 2 s  {summary['tracking_rms']:.3e} {'rad' if robot is None else 'rad or m'}"
          f"{'  DIVERGED' if summary['diverged'] else ''}")
    print(f"  compile {compile_s:.2f} s, run {run_s:.3f} s, {summary['plant_steps_per_s']:.3g} plant steps/s")
    print(f"  wrote {out}/log.npz, summary.json, simulate.png{', leg.gif' if args.animate else ''}")
    return summary
