"""What the commands build from their options: the loop, its settings, the legs, the reference, the Monte
Carlo configuration; and the refusals of a run as one-line option errors."""

from __future__ import annotations

from jaxleg.cli._options import OPTIONS, fail, steps

def loop_config(jaxleg, args, n_steps: int):
    config = jaxleg.LoopConfig(params=args.params, controller=args.controller, estimator=args.estimator,
                               accel=args.accel, n_steps=n_steps, plant=getattr(args, "plant", "jax"),
                               hold_compensation=getattr(args, "hold_compensation", "on") == "on",
                               friction_columns=args.friction_columns)
    try:
        return config.validate()
    except ValueError as error:
        fail(args.command, OPTIONS.get(getattr(error, "field", None), "--estimator"), str(error))


def loop_settings(jaxleg, args, dtype, joints: int = 4, **extra):
    effects = jaxleg.PlantEffects.none(dtype, joints, damping=args.damping, friction=args.friction,
                                       armature=args.armature, sensor_bias=args.sensor_bias)
    return jaxleg.LoopSettings.default(dtype, joints, p0=p0(jaxleg, args), max_trace=args.max_trace,
                                       forgetting=getattr(args, "forgetting", 1.0), noise_weight=args.noise_weight,
                                       q_noise=args.q_noise, qd_noise=args.qd_noise, effects=effects, **extra)


def p0(jaxleg, args) -> float:
    return jaxleg.DEFAULT_P0[args.estimator] if args.p0 is None else args.p0


def true_leg(jaxleg, p_nom, args):
    """simulate's plant: CoM distances off by --com-error, masses and inertias by the scenario's spreads."""
    return p_nom.replace(com=p_nom.com.at[:, 2].multiply(1.0 + args.com_error),
                         mass=p_nom.mass * (1.0 + args.mass_spread),
                         inertia=p_nom.inertia * (1.0 + args.inertia_spread))


def load_robot(jaxleg, args):
    """--robot's ``Robot``, and the options it cannot take yet refused as one-line option errors."""
    try:
        robot = jaxleg.Robot.from_file(args.robot)
    except ValueError as error:
        fail(args.command, "--robot", str(error))
    from jaxleg._step import check_robot
    try:
        check_robot(loop_config(jaxleg, args, 1), robot.params())
    except ValueError as error:
        fail(args.command, OPTIONS[error.field], str(error))
    for option, leg_only in (("--trajectory", getattr(args, "trajectory", "multisine") != "multisine"),
                             ("--animate", getattr(args, "animate", False))):
        if leg_only:
            fail(args.command, option, f"{getattr(args, option[2:])!r} with --robot; expected the multisine and no "
                                       "animation (the quintic and the animation are the leg's for now)")
    return robot


def robot_run(jaxleg, args, dtype):
    """simulate --robot's (p_nom, p_true, reference): the file's inertials for the model; the plant's with every
    body's CoM off by --com-error, its mass by --mass-spread and its rotational inertia about the CoM by
    --inertia-spread; the robot's default excitation."""
    robot = load_robot(jaxleg, args)
    pi = jaxleg.robot.scaled_inertials(robot.inertials(dtype), mass=1.0 + args.mass_spread,
                                       com=1.0 + args.com_error, inertia=1.0 + args.inertia_spread)
    return robot.params(dtype), robot.params(dtype, pi), jaxleg.robot.default_excitation(robot, dtype=dtype)


def make_reference(jaxleg, name, duration, dtype):
    return (jaxleg.default_multisine(dtype=dtype) if name == "multisine"
            else jaxleg.default_quintic(duration, dtype=dtype))


def monte_carlo_config(jaxleg, args, legs, chunk, tol, n_steps, seed):
    from jaxleg import montecarlo
    loop = loop_config(jaxleg, args, n_steps)
    return montecarlo.MonteCarloConfig.make(
        loop, legs=legs, spread=args.spread, tol=tol, chunk=chunk, seed=seed,
        time_chunk=steps(args.command, "--time-chunk", getattr(args, "time_chunk", 0.0)),
        block=getattr(args, "block", 0), mass_spread=args.mass_spread, inertia_spread=args.inertia_spread,
        kernel=getattr(args, "kernel", "auto"), unroll=getattr(args, "unroll", False),
        hold=steps(args.command, "--hold", args.hold), cutoff=getattr(args, "cutoff", 0.01), scenario=args.scenario)


def pick_kernel(command, config, p_nom, reference, settings):
    """config with its kernel chosen (``kernel_choice``), the choice printed in one line."""
    from jaxleg import montecarlo
    kernel, reason = montecarlo.kernel_choice(config, p_nom, reference, settings)
    names = {"xla": "the vmapped loop", "pallas": "Pallas kernels"}
    why = "as --kernel asked" if config.execution.kernel != "auto" else (reason or "it applies here")
    print(f"jaxleg {command}: kernel {kernel} ({names[kernel]}): {why}", flush=True)
    return config.replace(kernel=kernel)


def with_refusals(command, run, *args, **kwargs):
    """run(...), its refusals turned into the one-line error of the option they concern."""
    from jaxleg._distributed import ProcessMismatch
    from jaxleg._folder import FolderError
    try:
        return run(*args, **kwargs)
    except FolderError as error:
        fail(command, "--out", str(error))
    except ProcessMismatch as error:
        fail(command, "--process-id", str(error))
    except ValueError as error:
        if getattr(error, "field", None) in OPTIONS:
            fail(command, OPTIONS[error.field], str(error))
        raise
