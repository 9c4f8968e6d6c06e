"""Command line: ``python -m jaxleg simulate ...``."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors that name the option."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _positive(kind, name):
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a {kind.__name__}, got {text!r}") from None
        if not value > 0 or not np.isfinite(value):
            raise argparse.ArgumentTypeError(f"{name} must be positive and finite, got {text!r}")
        return value
    return parse


def _forgetting(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--forgetting must be a number, got {text!r}") from None
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"--forgetting must lie in (0, 1], got {text!r}")
    return value


def _fraction(name, low, high):
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not low < value < high:
            raise argparse.ArgumentTypeError(f"{name} must lie in ({low}, {high}), got {text!r}")
        return value
    return parse


def _non_negative(name):
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not value >= 0:
            raise argparse.ArgumentTypeError(f"{name} must be >= 0, got {text!r}")
        return value
    return parse


def _seed(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seed must be an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"--seed must be >= 0, got {text!r}")
    return value


def _parser() -> argparse.ArgumentParser:
    from jaxleg._closed_loop import ACCELERATIONS
    from jaxleg._controllers import CONTROLLERS, PARAMETRISATIONS
    from jaxleg._estimators import ESTIMATORS

    parser = _Parser(prog="jaxleg", description="Differentiable adaptive control of a 4-DoF robot leg.")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sim = commands.add_parser("simulate", help="the paper's experiment: adaptive computed torque + RLS on one leg")
    sim.add_argument("--duration", type=_positive(float, "--duration"), default=10.0, help="simulated s")
    sim.add_argument("--trajectory", choices=("quintic", "multisine"), default="multisine")
    sim.add_argument("--controller", choices=CONTROLLERS, default="ctc")
    sim.add_argument("--params", choices=PARAMETRISATIONS, default="com")
    sim.add_argument("--estimator", choices=ESTIMATORS, default="rls-sqrt")
    sim.add_argument("--forgetting", type=_forgetting, default=1.0, metavar="LAMBDA")
    sim.add_argument("--accel", choices=ACCELERATIONS, default="true")
    sim.add_argument("--com-error", type=_fraction("--com-error", -0.9, 2.0), default=0.2, metavar="F",
                     help="the true leg's CoM distances are off by this fraction")
    sim.add_argument("--payload", type=_non_negative("--payload"), default=0.0, metavar="KG")
    sim.add_argument("--payload-time", type=_non_negative("--payload-time"), default=5.0, metavar="S")
    sim.add_argument("--plant", choices=("jax", "mjx"), default="jax")
    sim.add_argument("--dtype", choices=("float32", "float64"), default="float64")
    sim.add_argument("--seed", type=_seed, default=0)
    sim.add_argument("--out", type=Path, default=Path("runs/simulate"), metavar="DIR")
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


def _write_atomic(path: Path, write) -> None:
    """Write through a temporary file in the same folder and rename it into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def simulate(args) -> dict:
    jax = _setup_jax(args.dtype)
    import jax.numpy as jnp

    import jaxleg

    dtype = jnp.dtype(args.dtype)
    p_nom = jax.tree.map(lambda x: x.astype(dtype), jaxleg.LegParams.default())
    p_true = p_nom.replace(com=p_nom.com.at[:, 2].multiply(1.0 + args.com_error))
    ref = (jaxleg.default_multisine(dtype=dtype) if args.trajectory == "multisine"
           else jaxleg.default_quintic(args.duration, dtype=dtype))
    n_steps = max(1, int(round(args.duration / 0.01)))
    config = jaxleg.LoopConfig(params=args.params, controller=args.controller, estimator=args.estimator,
                               accel=args.accel, n_steps=n_steps, plant=args.plant).validate()
    settings = jaxleg.LoopSettings.default(
        dtype, p0=1e6, forgetting=args.forgetting, payload_mass=args.payload,
        payload_time=args.payload_time if args.payload > 0 else np.inf)
    key = jax.random.key(args.seed)
    mjx_model = jaxleg.mjx_base_model(p_nom, config) if args.plant == "mjx" else None
    operands = (p_true, p_nom, ref, settings, key, None, mjx_model)

    start = time.perf_counter()
    compiled = jaxleg.rollout.lower(config, *operands).compile()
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
        "compile_s": compile_s,
        "run_s": run_s,
        "plant_steps_per_s": config.n_steps * config.substeps / run_s,
        "versions": _versions(),
        "device": str(jax.devices()[0].device_kind),
        "dtype": args.dtype,
    }
    out = args.out
    arrays = dict(t=log.t, q=log.q, qd=log.qd, q_ref=log.q_ref, tau=log.tau, theta_hat=log.theta_hat,
                  theta_true=log.theta_true, rel_error=log.rel_error, trace_p=log.trace_p,
                  pred_error=log.pred_error, diverged=log.diverged)
    _write_atomic(out / "log.npz", lambda f: np.savez(f, **arrays))
    _write_atomic(out / "summary.json", lambda f: f.write(json.dumps(summary, indent=2).encode()))

    import matplotlib
    matplotlib.use("Agg")
    from jaxleg import plotting
    names = list(jaxleg.COM_NAMES) if args.params == "com" else None
    fig = plotting.summary_figure(log, names)
    _write_atomic(out / "simulate.png", lambda f: fig.savefig(f, format="png", dpi=100))

    print(f"jaxleg simulate: {args.controller} + {args.estimator} ({args.params}, accel={args.accel}, "
          f"{args.plant} plant), "
          f"{args.trajectory}, {args.duration:g} s, CoM error {args.com_error:+.0%}, {args.dtype} on "
          f"{summary['device']}")
    print(f"  final relative parameter error {final:.3e} (identifiable {summary['final_rel_error_identifiable']:.3e})")
    print(f"  tracking RMS over the last 2 s  {tracking:.3e} rad{'  DIVERGED' if summary['diverged'] else ''}")
    print(f"  compile {compile_s:.2f} s, run {run_s:.3f} s, {summary['plant_steps_per_s']:.3g} plant steps/s")
    print(f"  wrote {out}/log.npz, summary.json, simulate.png")
    return summary


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "simulate":
        simulate(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
