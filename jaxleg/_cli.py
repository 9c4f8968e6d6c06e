"""Command line: ``python -m jaxleg simulate ...``."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from jaxleg._io import write_atomic

CPU_CHUNK, GPU_CHUNK = 128, 16384  # the Monte Carlo's default legs per chunk (--chunk 0)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors that name the option."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _fail(command: str, option: str, message: str):
    """Exit as argparse does on a bad option: one line on stderr naming it, status 2."""
    print(f"jaxleg {command}: error: argument {option}: {message}", file=sys.stderr)
    raise SystemExit(2)


def _number(name, kind=float, low=None, high=None, *, closed=(False, False)):
    """An argparse type: a finite `kind` in the interval (low, high), ends closed as `closed` says."""
    lo_ok = (lambda v: v >= low) if closed[0] else (lambda v: v > low)
    hi_ok = (lambda v: v <= high) if closed[1] else (lambda v: v < high)
    interval = (("[" if closed[0] else "(") + f"{'-inf' if low is None else low}, "
                + f"{'inf' if high is None else high}" + ("]" if closed[1] else ")"))

    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a {kind.__name__}, got {text!r}") from None
        if not (np.isfinite(value) and (low is None or lo_ok(value)) and (high is None or hi_ok(value))):
            raise argparse.ArgumentTypeError(f"{name} must lie in {interval}, got {text!r}")
        return value
    return parse


def _parser() -> argparse.ArgumentParser:
    from jaxleg._closed_loop import ACCELERATIONS
    from jaxleg._controllers import CONTROLLERS, PARAMETRISATIONS
    from jaxleg._estimators import ESTIMATORS

    parser = _Parser(prog="jaxleg", description="Differentiable adaptive control of a 4-DoF robot leg.")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def estimator_options(sub):
        sub.add_argument("--p0", type=_number("--p0", float, 0.0), default=None, metavar="X",
                         help="initial covariance scale, or the gain of the gradient laws (default: the "
                              "estimator's, see jaxleg.DEFAULT_P0)")
        sub.add_argument("--max-trace", type=_number("--max-trace", float, 0.0), default=np.inf, metavar="X",
                         help="cap on the covariance's trace (bounded-gain forgetting; default none)")

    def loop_options(sub, duration, out):
        sub.add_argument("--duration", type=_number("--duration", float, 0.0), default=duration, help="simulated s")
        sub.add_argument("--trajectory", choices=("quintic", "multisine"), default="multisine")
        sub.add_argument("--controller", choices=CONTROLLERS, default="ctc")
        sub.add_argument("--params", choices=PARAMETRISATIONS, default="com")
        sub.add_argument("--estimator", choices=ESTIMATORS, default="rls-sqrt")
        sub.add_argument("--forgetting", type=_number("--forgetting", float, 0.0, 1.0, closed=(False, True)), default=1.0, metavar="LAMBDA")
        estimator_options(sub)
        sub.add_argument("--accel", choices=ACCELERATIONS, default="true")
        sub.add_argument("--plant", choices=("jax", "mjx"), default="jax")
        sub.add_argument("--unroll", action="store_true",
                         help="write RK4's four stages out (GPU: about 1.6x faster, twice the compile time)")
        sub.add_argument("--dtype", choices=("float32", "float64"), default="float64")
        sub.add_argument("--seed", type=_number("--seed", int, 0, closed=(True, False)), default=0)
        sub.add_argument("--out", type=Path, default=Path(out), metavar="DIR")
        effects = sub.add_argument_group("plant-only effects (all joints; each off by default)")
        for flag, unit in (("--damping", "N m s/rad"), ("--friction", "N m, Coulomb"), ("--armature", "kg m^2"),
                           ("--sensor-bias", "N m, on the torque the estimator sees"),
                           ("--q-noise", "rad, position measurement noise std"),
                           ("--qd-noise", "rad/s, velocity measurement noise std")):
            low = None if flag == "--sensor-bias" else 0.0
            effects.add_argument(flag, type=_number(flag, float, low, closed=(True, False)), default=0.0,
                                 metavar="X", help=unit)

    sim = commands.add_parser("simulate", help="the paper's experiment: adaptive computed torque + RLS on one leg")
    loop_options(sim, 10.0, "runs/simulate")
    sim.add_argument("--com-error", type=_number("--com-error", float, -0.9, 2.0), default=0.2, metavar="F",
                     help="the true leg's CoM distances are off by this fraction")
    sim.add_argument("--payload", type=_number("--payload", float, 0.0, closed=(True, False)), default=0.0, metavar="KG")
    sim.add_argument("--payload-time", type=_number("--payload-time", float, 0.0, closed=(True, False)), default=5.0, metavar="S")

    mc = commands.add_parser("montecarlo", help="the adaptive loop over many perturbed legs: convergence statistics")
    loop_options(mc, 5.0, "runs/montecarlo")
    mc.add_argument("--legs", type=_number("--legs", int, 0), default=256, metavar="N")
    mc.add_argument("--spread", type=_number("--spread", float, 0.0, 0.95, closed=(True, False)), default=0.2, metavar="F",
                    help="CoM distances drawn uniformly within +-F of the nominal leg's")
    mc.add_argument("--tol", type=_number("--tol", float, 0.0, 1.0), default=0.05, metavar="F",
                    help="relative error under which a leg counts as converged")
    mc.add_argument("--chunk", type=_number("--chunk", int, 0, closed=(True, False)), default=0, metavar="N",
                    help=f"legs per chunk (0: {CPU_CHUNK} on a CPU; on a GPU --legs rounded up to a multiple of 128, "
                         f"at most {GPU_CHUNK})")
    mc.add_argument("--time-chunk", type=_number("--time-chunk", float, 0.0, closed=(True, False)), default=0.0,
                    metavar="S", help="simulated s per written piece, a multiple of 0.1 s (0: the whole run)")
    mc.add_argument("--block", type=_number("--block", int, 0, closed=(True, False)), default=0, metavar="N",
                    help="legs per vectorised block, a divisor of --chunk (0: chunk / devices); fix it for "
                         "bit-identical results on any number of devices (float32 on a CPU: any number above one)")
    mc.add_argument("--kernel", choices=("xla", "pallas"), default="xla",
                    help="'pallas': each control step of a block of legs runs as a few Pallas kernels (GPU; no noise, "
                         "jax plant)")
    mc.add_argument("--mass-spread", type=_number("--mass-spread", float, 0.0, 0.95, closed=(True, False)),
                    default=0.0, metavar="F")
    mc.add_argument("--inertia-spread", type=_number("--inertia-spread", float, 0.0, 0.95, closed=(True, False)),
                    default=0.0, metavar="F")
    tune = commands.add_parser("tune", help="tune excitation, gains and estimator by gradient descent (optax)")
    tune.add_argument("--legs", type=_number("--legs", int, 0), default=8, metavar="N", help="training legs")
    tune.add_argument("--iters", type=_number("--iters", int, 0, closed=(True, False)), default=30, metavar="K")
    tune.add_argument("--seed", type=_number("--seed", int, 0, closed=(True, False)), default=0)
    tune.add_argument("--out", type=Path, default=Path("runs/tune"), metavar="DIR")
    tune.add_argument("--duration", type=_number("--duration", float, 0.0), default=2.0, metavar="S",
                      help="training episode, simulated s")
    tune.add_argument("--heldout", type=_number("--heldout", int, 0), default=64, metavar="N",
                      help="held-out legs for the before/after evaluation")
    tune.add_argument("--eval-duration", type=_number("--eval-duration", float, 0.0), default=5.0, metavar="S")
    tune.add_argument("--lr", type=_number("--lr", float, 0.0), default=0.02, help="Adam's learning rate")
    tune.add_argument("--spread", type=_number("--spread", float, 0.0, 0.95, closed=(True, False)), default=0.3,
                      metavar="F")
    tune.add_argument("--tol", type=_number("--tol", float, 0.0, 1.0), default=0.01, metavar="F",
                      help="relative error under which a held-out leg counts as converged")
    tune.add_argument("--dtype", choices=("float32", "float64"), default="float64")
    tune.add_argument("--controller", choices=CONTROLLERS, default="ctc")
    tune.add_argument("--params", choices=PARAMETRISATIONS, default="com")
    tune.add_argument("--estimator", choices=ESTIMATORS, default="rls-sqrt")
    estimator_options(tune)
    return parser


def _versions() -> dict:
    import importlib.metadata as md
    import jax
    out = {"jax": jax.__version__, "jaxlib": md.version("jaxlib")}
    for name in ("mujoco", "mujoco-mjx", "jaxleg"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


def _setup_jax(dtype: str):
    import jax
    jax.config.update("jax_enable_x64", dtype == "float64")
    cache = Path(os.environ.get("JAXLEG_CACHE_DIR", Path.home() / ".cache" / "jaxleg" / "jax"))
    jax.config.update("jax_compilation_cache_dir", str(cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return jax


def _loop_config(jaxleg, args, n_steps: int):
    config = jaxleg.LoopConfig(params=args.params, controller=args.controller, estimator=args.estimator,
                               accel=getattr(args, "accel", "true"), n_steps=n_steps,
                               plant=getattr(args, "plant", "jax"), unroll=getattr(args, "unroll", False))
    try:
        return config.validate()
    except ValueError as error:
        _fail(args.command, "--estimator", str(error))


def _settings(jaxleg, args, dtype):
    effects = jaxleg.PlantEffects.none(dtype, damping=args.damping, friction=args.friction,
                                       armature=args.armature, sensor_bias=args.sensor_bias)
    extra = dict(payload_mass=args.payload, payload_time=args.payload_time if args.payload > 0 else np.inf) \
        if args.command == "simulate" else {}
    return jaxleg.LoopSettings.default(dtype, p0=_p0(jaxleg, args), max_trace=args.max_trace,
                                       forgetting=args.forgetting, q_noise=args.q_noise,
                                       qd_noise=args.qd_noise, effects=effects, **extra)


def _p0(jaxleg, args) -> float:
    return jaxleg.DEFAULT_P0[args.estimator] if args.p0 is None else args.p0


def simulate(args) -> dict:
    jax = _setup_jax(args.dtype)
    import jax.numpy as jnp

    import jaxleg

    dtype = jnp.dtype(args.dtype)
    p_nom = jax.tree.map(lambda x: x.astype(dtype), jaxleg.LegParams.default())
    p_true = p_nom.replace(com=p_nom.com.at[:, 2].multiply(1.0 + args.com_error))
    ref = _reference(jaxleg, args.trajectory, args.duration, dtype)
    n_steps = max(1, int(round(args.duration / 0.01)))
    config = _loop_config(jaxleg, args, n_steps)
    settings = _settings(jaxleg, args, dtype)
    key = jax.random.key(args.seed)
    mjx_model = jaxleg.mjx_base_model(p_nom, config) if args.plant == "mjx" else None
    operands = (p_true, p_nom, ref, settings, key, None, mjx_model)

    start = time.perf_counter()
    compiled = jaxleg.rollout.lower(config, *operands).compile(jaxleg.compiler_options())
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    log = jax.block_until_ready(compiled(*operands))
    run_s = time.perf_counter() - start
    log = jax.tree.map(np.asarray, log)

    last = min(len(log.t), int(round(2.0 / config.control_dt)))
    tracking = float(np.sqrt(np.mean((log.q - log.q_ref)[-last:] ** 2)))
    final = float(np.linalg.norm(log.theta_hat[-1] - log.theta_true[-1]) / np.linalg.norm(log.theta_true[-1]))
    summary = {
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "final_rel_error": final,
        "final_rel_error_identifiable": float(log.rel_error[-1]),
        "tracking_rms": tracking,
        "diverged": bool(log.diverged[-1]),
        "nonphysical_steps_fraction": float(np.mean(~log.physical)),
        "compile_s": compile_s,
        "run_s": run_s,
        "plant_steps_per_s": config.n_steps * config.substeps / run_s,
        "versions": _versions(),
        "device": str(jax.devices()[0].device_kind),
        "dtype": args.dtype,
    }
    out = args.out
    write_atomic(out / "log.npz", lambda f: np.savez(f, **log._asdict()))
    write_atomic(out / "summary.json", lambda f: f.write(json.dumps(summary, indent=2).encode()))

    import matplotlib
    matplotlib.use("Agg")
    from jaxleg import plotting
    names = list(jaxleg.COM_NAMES) if args.params == "com" else None
    fig = plotting.summary_figure(log, names)
    write_atomic(out / "simulate.png", lambda f: fig.savefig(f, format="png", dpi=100))

    print(f"jaxleg simulate: {args.controller} + {args.estimator} ({args.params}, accel={args.accel}, "
          f"{args.plant} plant), "
          f"{args.trajectory}, {args.duration:g} s, CoM error {args.com_error:+.0%}, {args.dtype} on "
          f"{summary['device']}")
    print(f"  final relative parameter error {final:.3e} (identifiable {summary['final_rel_error_identifiable']:.3e})")
    print(f"  tracking RMS over the last 2 s  {tracking:.3e} rad{'  DIVERGED' if summary['diverged'] else ''}")
    print(f"  compile {compile_s:.2f} s, run {run_s:.3f} s, {summary['plant_steps_per_s']:.3g} plant steps/s")
    print(f"  wrote {out}/log.npz, summary.json, simulate.png")
    return summary


def _reference(jaxleg, name, duration, dtype):
    return (jaxleg.default_multisine(dtype=dtype) if name == "multisine"
            else jaxleg.default_quintic(duration, dtype=dtype))


def _auto_chunk(legs: int, platform: str) -> int:
    """The Monte Carlo's default legs per chunk: small on a CPU, a GPU's fill of whole Pallas blocks elsewhere."""
    from jaxleg._monte_carlo import PALLAS_BLOCK
    if platform == "cpu":
        return CPU_CHUNK
    return min(GPU_CHUNK, -(-legs // PALLAS_BLOCK) * PALLAS_BLOCK)


def montecarlo(args) -> dict:
    jax = _setup_jax(args.dtype)
    import jax.numpy as jnp

    import jaxleg
    from jaxleg import _monte_carlo

    dtype = jnp.dtype(args.dtype)
    p_nom = jax.tree.map(lambda x: x.astype(dtype), jaxleg.LegParams.default())
    loop = _loop_config(jaxleg, args, max(1, int(round(args.duration / 0.01))))
    chunk = args.chunk or _auto_chunk(args.legs, jax.default_backend())
    config = _monte_carlo.MonteCarloConfig(
        loop=loop, trajectory=args.trajectory, legs=args.legs, spread=args.spread, forgetting=args.forgetting,
        tol=args.tol, chunk=chunk, dtype=args.dtype, seed=args.seed,
        time_chunk=int(round(args.time_chunk / loop.control_dt)), block=args.block,
        mass_spread=args.mass_spread, inertia_spread=args.inertia_spread, kernel=args.kernel)
    try:
        config._replace(time_chunk=0, block=0).validate()
    except ValueError as error:
        _fail("montecarlo", "--kernel", str(error))
    for flag, field in (("--time-chunk", "time_chunk"), ("--block", "block")):
        try:
            config._replace(**{f: 0 for f in ("time_chunk", "block") if f != field}).validate()
        except ValueError as error:
            _fail("montecarlo", flag, str(error))
    settings = _settings(jaxleg, args, dtype)
    if args.kernel == "pallas" and (args.q_noise or args.qd_noise):
        _fail("montecarlo", "--kernel", f"'pallas' with --q-noise {args.q_noise:g} --qd-noise {args.qd_noise:g}; "
              "expected no measurement noise (the kernel draws no random numbers: use --kernel xla)")
    ref = _reference(jaxleg, args.trajectory, args.duration, dtype)
    try:
        stats, timing = _monte_carlo.run_monte_carlo(config, p_nom, ref, settings, args.out)
    except ValueError as error:  # the folder, or a block the Pallas kernels cannot take
        _fail("montecarlo", "--block" if str(error).startswith("MonteCarloConfig.block") else "--out", str(error))
    summary = _monte_carlo.summarise(stats, config, settings, timing, _versions())
    write_atomic(args.out / "summary.json", lambda f: f.write(json.dumps(summary, indent=2).encode()))
    _monte_carlo.plot_summary(stats, config, args.out)
    rate = summary["plant_steps_per_s"]
    print(f"jaxleg montecarlo: {args.legs} legs, CoM spread +-{args.spread:.0%}, {args.duration:g} s, "
          f"{args.controller} + {args.estimator} ({args.params}, accel={args.accel}, {args.plant} plant), "
          f"{args.dtype} on {', '.join(summary['devices'])}")
    print(f"  throughput {rate:.3g} leg plant steps/s, compile {timing['compile_s']:.1f} s, "
          f"run {timing['run_s']:.1f} s" if rate else "  (all chunks were already done)")
    ct, fe = summary["convergence_time_s"], summary["final_rel_error"]
    fmt = lambda x: "-" if x is None else f"{x:.3g}"
    print(f"  {'converged fraction':26s} {summary['converged_fraction']:.3f} (tol {args.tol:g})")
    print(f"  {'convergence time s':26s} p5 {fmt(ct['p5'])}  p50 {fmt(ct['p50'])}  p95 {fmt(ct['p95'])}")
    print(f"  {'final relative error':26s} p5 {fmt(fe['p5'])}  p50 {fmt(fe['p50'])}  p95 {fmt(fe['p95'])}  "
          f"max {fmt(fe['max'])}")
    print(f"  {'tracking RMS rad':26s} p50 {fmt(summary['tracking_rms']['p50'])}  "
          f"p95 {fmt(summary['tracking_rms']['p95'])}")
    nonphysical = summary["nonphysical"]
    if nonphysical["legs_fraction"] is not None:
        print(f"  {'non-physical estimates':26s} in {nonphysical['legs_fraction']:.3f} of the legs, "
              f"{nonphysical['steps_fraction']:.3f} of the steps")
    print(f"  {'diverged legs':26s} {summary['diverged']}")
    print(f"  wrote {args.out}/summary.json, montecarlo.png and {-(-args.legs // config.chunk)} chunk files")
    return summary


def tune(args) -> dict:
    jax = _setup_jax(args.dtype)
    import shutil

    import jax.numpy as jnp

    import jaxleg
    from jaxleg import _monte_carlo

    dtype = jnp.dtype(args.dtype)
    p_nom = jax.tree.map(lambda x: x.astype(dtype), jaxleg.LegParams.default())
    ref0 = jaxleg.default_multisine(dtype=dtype)
    settings0 = jaxleg.LoopSettings.default(dtype, p0=_p0(jaxleg, args), max_trace=args.max_trace,
                                            q_noise=1e-4, qd_noise=1e-3)  # rad, rad/s
    eval_loop = _loop_config(jaxleg, args, max(1, int(round(args.eval_duration / 0.01))))
    config = jaxleg.TuneConfig(loop=eval_loop._replace(n_steps=max(1, int(round(args.duration / 0.01)))))
    legs, keys = jaxleg.tuning_legs(p_nom, args.legs, args.spread, args.seed)
    start = time.perf_counter()
    print(f"jaxleg tune: {args.controller} + {args.estimator} ({args.params}), {args.legs} training legs, "
          f"{args.duration:g} s episodes, {args.iters} Adam steps, "
          f"{args.dtype} on {jax.devices()[0].device_kind}")
    result = jaxleg.tune(config, p_nom, ref0, settings0, legs, keys, iters=args.iters, learning_rate=args.lr)
    grad_error = jaxleg.grad_check(config, p_nom, ref0, settings0, legs, keys)
    info_config = config._replace(loss="information")
    info = jaxleg.tune(info_config, p_nom, ref0, settings0, legs, keys, iters=args.iters, learning_rate=args.lr)
    tune_s = time.perf_counter() - start

    variants = {
        "before": ("multisine", ref0, settings0),
        "after": ("multisine-tuned", result.reference, result.settings),
        "quintic": ("quintic", jaxleg.default_quintic(args.eval_duration, dtype=dtype), settings0),
        "information": ("multisine-information", info.reference, settings0),
    }
    heldout = {}
    for name, (label, ref, settings) in variants.items():
        folder = args.out / f"heldout_{name}"
        shutil.rmtree(folder, ignore_errors=True)  # the settings change from run to run: start afresh
        mc = _monte_carlo.MonteCarloConfig(loop=eval_loop, trajectory=label, legs=args.heldout, spread=args.spread,
                                           forgetting=float(settings.forgetting), tol=args.tol, chunk=args.heldout,
                                           dtype=args.dtype, seed=args.seed + 1)
        stats, _ = _monte_carlo.run_monte_carlo(mc, p_nom, ref, settings, folder, progress=False)
        ok = ~stats.diverged
        conv = stats.convergence_time[ok]
        median = float(np.median(conv)) if ok.any() else np.inf
        heldout[name] = {"converged_fraction": float(np.mean(np.isfinite(conv))) if ok.any() else 0.0,
                         "median_convergence_time_s": median if np.isfinite(median) else None,  # None: not reached
                         "final_rel_error_p50": float(np.median(stats.final_rel_error[ok])) if ok.any() else None,
                         "diverged": int(np.sum(stats.diverged))}
        heldout[name]["_convergence"] = conv

    as_list = lambda x: np.asarray(x).tolist()
    describe = lambda ref, st: {"sin_coef": as_list(ref.sin_coef), "cos_coef": as_list(ref.cos_coef),
                                "kp": as_list(st.gains.kp), "kd": as_list(st.gains.kd),
                                "forgetting": float(st.forgetting), "p0": float(st.p0)}
    summary = {
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "loss_initial": float(result.losses[0]), "loss_final": float(np.min(result.losses)),  # the returned iterate
        "loss_history": as_list(result.losses), "grad_check_rel_error": grad_error,
        "tuned": describe(result.reference, result.settings),
        "information": {"loss_initial": float(info.losses[0]), "loss_final": float(np.min(info.losses)),
                        "reference": describe(info.reference, settings0)},
        "heldout": {k: {f: v for f, v in h.items() if not f.startswith("_")} for k, h in heldout.items()},
        "heldout_seed": args.seed + 1, "training_seed": args.seed, "tune_s": tune_s,
        "versions": _versions(), "device": str(jax.devices()[0].device_kind), "dtype": args.dtype,
    }
    write_atomic(args.out / "summary.json", lambda f: f.write(json.dumps(summary, indent=2).encode()))
    import matplotlib
    matplotlib.use("Agg")
    from jaxleg import plotting
    fig = plotting.tuning_figure(result.losses, info.losses, {k: h["_convergence"] for k, h in heldout.items()})
    write_atomic(args.out / "tune.png", lambda f: fig.savefig(f, format="png", dpi=100))

    print(f"  loss {summary['loss_initial']:.4g} -> {summary['loss_final']:.4g}; gradient vs central difference "
          f"{grad_error:.2e}; {tune_s:.1f} s")
    print(f"  held-out legs (seed {args.seed + 1}, {args.heldout} legs, {args.eval_duration:g} s):")
    for name, h in summary["heldout"].items():
        med = h["median_convergence_time_s"]
        print(f"    {name:12s} converged {h['converged_fraction']:.3f}, median convergence "
              f"{'-' if med is None else f'{med:.2f} s'}, median final error "
              f"{'-' if h['final_rel_error_p50'] is None else format(h['final_rel_error_p50'], '.2e')}")
    print(f"  wrote {args.out}/summary.json, tune.png")
    return summary


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    {"simulate": simulate, "montecarlo": montecarlo, "tune": tune}[args.command](args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
