"""``jaxleg tune``: excitation, gains and estimator tuned by gradient descent, judged on held-out legs."""

from __future__ import annotations

import json
import time
from pathlib import Path

from jaxleg._io import write_atomic
from jaxleg._robot import joints_of
from jaxleg.cli._build import (load_robot, loop_config, loop_settings, monte_carlo_config, pick_kernel,
                               with_refusals)
from jaxleg.cli._options import describe, resolve, steps
from jaxleg.cli._runtime import check_out, setup_jax
def tune(args) -> dict:
    resolve(args)
    check_out("tune", args.out)
    train_steps = steps("tune", "--duration", args.duration)
    eval_steps = steps("tune", "--eval-duration", args.eval_duration)
    jax = setup_jax(args.dtype, split_cpu=True)
    import jax.numpy as jnp

    import jaxleg

    dtype = jnp.dtype(args.dtype)
    if args.robot is None:
        p_nom = jax.tree.map(lambda x: x.astype(dtype), jaxleg.LegParams.default())
        ref0 = jaxleg.default_multisine(dtype=dtype)
    else:  # the robot's default excitation tuned; its base parameters unless --params inertial
        robot = load_robot(jaxleg, args)
        p_nom, ref0 = robot.params(dtype), jaxleg.robot.default_excitation(robot, dtype=dtype)
    settings0 = loop_settings(jaxleg, args, dtype, joints_of(p_nom))
    eval_loop = loop_config(jaxleg, args, eval_steps)
    config = jaxleg.tuning.TuneConfig(loop=eval_loop._replace(n_steps=train_steps))
    legs, keys = jaxleg.tuning.training_legs(p_nom, args.legs, args.spread, args.seed, mass_spread=args.mass_spread,
                                    inertia_spread=args.inertia_spread)
    start = time.perf_counter()
    what = "legs" if args.robot is None else f"{p_nom.robot.name} robots ({p_nom.robot.nv} joints)"
    print(f"jaxleg tune: {args.controller} + {args.estimator} ({args.params}), {args.legs} training {what}, "
          f"{args.duration:g} s episodes, {args.iters} Adam steps, "
          f"{args.dtype} on {jax.devices()[0].device_kind}")
    print(f"  {describe(args)}")
    result = jaxleg.tuning.tune(config, p_nom, ref0, settings0, legs, keys, iters=args.iters, learning_rate=args.lr)
    grad_error = jaxleg.tuning.grad_check(config, p_nom, ref0, settings0, legs, keys)
    info_config = config._replace(loss="information")
    info = jaxleg.tuning.tune(info_config, p_nom, ref0, settings0, legs, keys, iters=args.iters, learning_rate=args.lr)
    tune_s = time.perf_counter() - start

    variants = {
        "before": (ref0, settings0),
        "after": (result.reference, result.settings),
        "quintic": (jaxleg.default_quintic(args.eval_duration, dtype=dtype), settings0),
        "information": (info.reference, settings0),
    }
    if args.robot is not None:  # the quintic is the leg's
        del variants["quintic"]
    mc = monte_carlo_config(jaxleg, args, args.heldout, args.heldout, args.tol, eval_steps, args.seed + 1)
    mc = pick_kernel("tune", mc, p_nom, ref0, settings0)
    heldout, stats_of = with_refusals("tune", jaxleg.tuning.evaluate_heldout, mc, p_nom, variants, args.out)

    summary = {
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "scenario": args.scenario,
        **jaxleg.tune_summary(result, info, settings0, grad_error, heldout),
        "heldout_seed": args.seed + 1, "training_seed": args.seed, "tune_s": tune_s,
        "versions": jaxleg.versions(), "device": str(jax.devices()[0].device_kind), "dtype": args.dtype,
    }
    write_atomic(args.out / "summary.json", lambda f: f.write(json.dumps(summary, indent=2).encode()))
    from jaxleg import plotting
    fig = plotting.tuning_figure(result.losses, info.losses, {k: s.convergence_time for k, s in stats_of.items()},
                                 args.eval_duration)
    plotting.save(fig, args.out / "tune.png")

    print(f"  loss {summary['loss_initial']:.4g} -> {summary['loss_final']:.4g}; gradient vs central difference "
          f"{grad_error:.2e}; {tune_s:.1f} s")
    print(f"  held-out legs (seed {args.seed + 1}, {args.heldout} legs, {args.eval_duration:g} s, tol {args.tol:g}, "
          f"hold {args.hold:g} s, scenario {args.scenario}):")
    for name, h in summary["heldout"].items():
        med, lo_hi = h["median_convergence_time_s"], h["converged_ci95"]
        print(f"    {name:12s} converged {h['converged_fraction']:.3f} [{lo_hi[0]:.3f}, {lo_hi[1]:.3f}], median "
              f"convergence {'never' if med is None else f'{med:.2f} s'}, median final error "
              f"{'-' if h['final_rel_error_p50'] is None else format(h['final_rel_error_p50'], '.2e')}")
    print(f"  wrote {args.out}/summary.json, tune.png")
    return summary
