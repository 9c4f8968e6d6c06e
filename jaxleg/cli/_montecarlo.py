"""``jaxleg montecarlo``: many perturbed legs, their convergence statistics."""

from __future__ import annotations

import json
import os
import sys
import time

from jaxleg._defaults import auto_chunk
from jaxleg._io import write_atomic
from jaxleg._reports import versions
from jaxleg._robot import joints_of
from jaxleg.cli._build import (load_robot, loop_settings, make_reference, monte_carlo_config, pick_kernel,
                               with_refusals)
from jaxleg.cli._options import describe, print_deviations, resolve, steps
from jaxleg.cli._runtime import (check_out, device_layout, end_together, process_options, say, setup_jax,
                                 start_processes)


def montecarlo(args) -> dict:
    resolve(args)
    processes = process_options(args)
    check_out("montecarlo", args.out)
    n_steps = steps("montecarlo", "--duration", args.duration)
    jax = setup_jax(args.dtype, split_cpu=True)
    start_processes(jax, processes, args)
    if processes is None:
        return run_montecarlo(args, jax, n_steps, None)
    ending = end_together()
    try:
        run_montecarlo(args, jax, n_steps, ending)
    except SystemExit as refused:  # its one line said why
        ending.leave(refused.code if isinstance(refused.code, int) else 1)
    ending.leave(0)


def run_montecarlo(args, jax, n_steps: int, ending) -> dict:
    """The run, its summary and its report, once the processes (if several, ``ending`` their end) have joined."""
    import jax.numpy as jnp

    import jaxleg
    from jaxleg import montecarlo

    dtype = jnp.dtype(args.dtype)
    if args.robot is None:
        p_nom = jax.tree.map(lambda x: x.astype(dtype), jaxleg.LegParams.default())
        ref = make_reference(jaxleg, args.trajectory, args.duration, dtype)
    else:  # the robot's bodies perturbed as --spread (each CoM), --mass-spread and --inertia-spread say
        robot = load_robot(jaxleg, args)
        p_nom, ref = robot.params(dtype), jaxleg.robot.default_excitation(robot, dtype=dtype)
    chunk = args.chunk or auto_chunk(args.legs, jax.default_backend(), jax.device_count())
    config = monte_carlo_config(jaxleg, args, args.legs, chunk, args.tol, n_steps, args.seed)
    with_refusals("montecarlo", config.validate)
    settings = loop_settings(jaxleg, args, dtype, joints_of(p_nom))
    config = pick_kernel("montecarlo", config, p_nom, ref, settings)
    layout = device_layout(jax, config)
    processes = f" in {layout['processes']} processes" if layout["processes"] > 1 else ""
    print(f"jaxleg montecarlo: {layout['devices']} {layout['platform']} device(s){processes} "
          f"({layout['devices_from']}), chunks of {layout['chunk']} legs, {layout['block']} legs per device",
          flush=True)
    summary_of = lambda stats, timing: {**montecarlo.summarise(
        stats, config, settings, timing, versions(), montecarlo.read_well_determined(args.out), p_nom),
        "layout": layout}
    written = {}

    def finish(stats, timing):  # process 0, the folder still locked: no second run interleaves with these files
        from jaxleg import plotting
        written["summary"] = summary = summary_of(stats, timing)
        write_atomic(args.out / "summary.json", lambda f: f.write(json.dumps(summary, indent=2).encode()))
        plotting.save(plotting.monte_carlo_figure(stats, config), args.out / "montecarlo.png")
    try:
        stats, timing = with_refusals("montecarlo", montecarlo.run_monte_carlo, config, p_nom, ref, settings, args.out,
                             finish=finish)
    except Exception as error:  # past the checks, a failure of one process of several is a collective's
        if ending is None:
            raise
        if ending.stopping.wait(3.0):  # a signal to this process broke the collective: its thread ends it
            time.sleep(60.0)
        say(f"process {jax.process_index()}: the run failed ({type(error).__name__}: "
             f"{str(error).splitlines()[0][:200]}; another process stopped? see its output); the folder is "
             "resumable: start the same commands again")
        os._exit(1)  # JAX's exit would wait on its shutdown barrier, then abort with a C++ stack
    if ending is not None and ending.stopping.wait(0.5):  # a signal came as the run ended: its thread ends it
        time.sleep(60.0)
    if jax.process_index() > 0:
        print(f"jaxleg montecarlo: process {jax.process_index()} of {jax.process_count()} done; process 0 wrote "
              f"{args.out}")
        return summary_of(stats, timing)
    summary = written["summary"]
    rate = summary["plant_steps_per_s"]
    what = "legs" if args.robot is None else f"{p_nom.robot.name} robots ({p_nom.robot.nv} joints)"
    print(f"jaxleg montecarlo: {args.legs} {what}, CoM spread +-{args.spread:.0%}, {args.duration:g} s, "
          f"{args.controller} + {args.estimator} ({args.params}, {args.trajectory}, {args.plant} plant"
          f"{', friction columns' if args.friction_columns else ''}), {args.dtype} on {', '.join(summary['devices'])}")
    print(f"  {describe(args)}")
    print_deviations(args)
    print(f"  throughput {rate:.3g} leg plant steps/s, compile {timing['compile_s']:.1f} s, "
          f"run {timing['run_s']:.1f} s" if rate else "  (no plant steps were timed)")
    print(montecarlo.format_summary(summary))
    if summary["converged_at_start"] > 0:
        print(f"  warning: {summary['converged_at_start']:.1%} of the legs are within --tol {args.tol:g} at t = 0: "
              "the tolerance is looser than the perturbation, so their convergence says nothing", file=sys.stderr)
    chunks = -(-args.legs // config.execution.chunk)
    print(f"  wrote {args.out}/summary.json, legs.npz, montecarlo.png and {chunks} chunk files")
    return summary
