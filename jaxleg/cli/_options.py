"""The command line's options: the parser, its checks, the defaults a preset and a scenario fill in."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from jaxleg._defaults import CONTROL_DT, CPU_BLOCK, GPU_CHUNK
from jaxleg._reports import versions

COMMANDS = {"simulate": "one leg under the adaptive loop: computed torque + RLS",
            "montecarlo": "many perturbed legs under the loop: convergence statistics",
            "tune": "excitation, gains and estimator tuned by gradient descent (optax)"}
MAX_SECONDS = 1e6  # s, the longest simulated time an option takes (1e8 control steps)
# the options a scenario sets, and their LoopSettings / MonteCarloConfig names
SCENARIO_OPTIONS = ("accel", "q_noise", "qd_noise", "mass_spread", "inertia_spread", "damping", "friction",
                    "sensor_bias")
LOOP_DEFAULTS = dict(trajectory="multisine", controller="ctc", estimator="rls-sqrt", params="com", forgetting=1.0,
                     hold_compensation="on")


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors that name the option, and no abbreviated options."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, allow_abbrev=False, **kwargs)

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def fail(command: str, option: str, message: str):
    """Exit as argparse does on a bad option: one line on stderr naming it, status 2."""
    message = " ".join(str(message).split())
    print(f"jaxleg {command}: error: argument {option}: {message}", file=sys.stderr)
    raise SystemExit(2)


def number(name, kind=float, low=None, high=None, *, closed=(False, False)):
    """An argparse type: a finite `kind` in the interval (low, high), ends closed as `closed` says."""
    lo_ok = (lambda v: v >= low) if closed[0] else (lambda v: v > low)
    hi_ok = (lambda v: v <= high) if closed[1] else (lambda v: v < high)
    interval = (("[" if closed[0] else "(") + f"{'-inf' if low is None else low}, "
                + f"{'inf' if high is None else high}" + ("]" if closed[1] else ")"))

    def parse(text):
        try:
            value = kind(text)
        except (ValueError, OverflowError):
            raise argparse.ArgumentTypeError(f"{name} must be a {kind.__name__}, got {text!r}") from None
        if not (np.isfinite(value) and (low is None or lo_ok(value)) and (high is None or hi_ok(value))):
            raise argparse.ArgumentTypeError(f"{name} must lie in {interval}, got {text!r}")
        return value
    return parse


def steps(command: str, option: str, seconds: float, period: float = CONTROL_DT) -> int:
    """seconds as a whole number of control periods; refused naming the option if it is not one."""
    steps = seconds / period
    if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
        fail(command, option, f"{seconds!r} s is not a whole number of control periods ({period:g} s); "
              f"expected a multiple of {period:g} s")
    return int(round(steps))


def version_line() -> str:
    """jaxleg's version and those of what its numbers depend on (``versions``), for --version."""
    found = versions()
    jaxleg = found.pop("jaxleg")
    found = [f"{name} {version or 'not installed'}" for name, version in found.items()]
    return f"jaxleg {jaxleg} ({', '.join(found)})"


def parser() -> argparse.ArgumentParser:
    from jaxleg._measurement import ACCELERATIONS
    from jaxleg._controllers import CONTROLLERS, PARAMETRISATIONS
    from jaxleg._estimators import ESTIMATORS
    from jaxleg._scenarios import PRESETS, SCENARIOS

    listing = "\n".join(f"  {name:12s}{what}" for name, what in COMMANDS.items())
    parser = Parser(prog="jaxleg", formatter_class=argparse.RawDescriptionHelpFormatter,
                     description="Differentiable adaptive control of a 4-DoF robot leg.\n\ncommands (python -m "
                                 f"jaxleg COMMAND --help for each one's options):\n{listing}")
    parser.add_argument("--version", action="version", version=version_line())
    commands = parser.add_subparsers(dest="command", required=True, parser_class=Parser, metavar="COMMAND",
                                     help=", ".join(COMMANDS))
    seconds = lambda name, low=0.0, closed=(False, True): number(name, float, low, MAX_SECONDS, closed=closed)

    def groups(sub) -> dict:
        """A command's option groups, in the order --help lists them."""
        return {name: sub.add_argument_group(title) for name, title in (
            ("experiment", "experiment"), ("strategy", "controller and estimator"),
            ("scenario", "scenario (sensors, population, plant)"),
            ("effects", "plant-only effects and sensors (all joints; default: the scenario's)"),
            ("output", "output and precision"), ("performance", "performance"),
            ("processes", "several processes (jax.distributed; on Slurm or Open MPI detected without these)"))}

    def estimator_options(g):
        g.add_argument("--p0", type=number("--p0", float, 0.0), default=None, metavar="X",
                       help="initial covariance scale, or the gain of the gradient laws (default: the "
                            "estimator's, see jaxleg.DEFAULT_P0)")
        g.add_argument("--max-trace", type=number("--max-trace", float, 0.0), default=np.inf, metavar="X",
                       help="cap on the covariance's trace (bounded-gain forgetting; default none)")
        g.add_argument("--friction-columns", action="store_true",
                       help="the estimator also fits viscous, Coulomb and offset torques per joint (12 columns); "
                            "computed torque compensates the estimated friction")

    def scenario_options(sub, g, default):
        g["scenario"].add_argument("--scenario", choices=tuple(SCENARIOS), default=None,
                                   help=f"sensors, population and plant-only effects (default {default}, or the "
                                        "preset's; the options below override its values: see jaxleg.scenarios)")
        sub.set_defaults(scenario_default=default)
        g["scenario"].add_argument("--accel", choices=ACCELERATIONS, default=None,
                                   help="the regressor's acceleration (default: the scenario's)")
        for flag, unit in (("--damping", "N m s/rad"), ("--friction", "N m, Coulomb"),
                           ("--sensor-bias", "N m, on the torque the estimator sees"),
                           ("--q-noise", "rad, position measurement noise std"),
                           ("--qd-noise", "rad/s, velocity measurement noise std")):
            low = None if flag == "--sensor-bias" else 0.0
            g["effects"].add_argument(flag, type=number(flag, float, low, closed=(True, False)), default=None,
                                      metavar="X", help=unit)
        g["effects"].add_argument("--armature", type=number("--armature", float, 0.0, closed=(True, False)),
                                  default=0.0, metavar="X", help="kg m^2 (default 0)")

    def robot_option(g):
        g.add_argument("--robot", type=Path, default=None, metavar="PATH",
                       help="a robot from an MJCF (.xml) or URDF (.urdf) file instead of the paper's leg (its base "
                            "parameters by default; the jax plant, the multisine about the middle of each joint's "
                            "range)")

    def spread_options(g, what):
        for flag in ("--mass-spread", "--inertia-spread"):
            g.add_argument(flag, type=number(flag, float, 0.0, 0.95, closed=(True, False)), default=None,
                           metavar="F", help=f"{what} (default: the scenario's)")

    def loop_options(sub, duration, out, scenario):
        g = groups(sub)
        g["experiment"].add_argument("--duration", type=seconds("--duration"), default=duration, metavar="S",
                                     help="simulated s, a multiple of the 0.01 s control period")
        g["experiment"].add_argument(
            "--preset", choices=tuple(PRESETS), default=None,
            help="'paper': the paper's quintic, plain RLS (r = 1), no hold compensation, the ideal "
                 "scenario; the options below override it, and the command prints its deviations")
        g["experiment"].add_argument("--trajectory", choices=("quintic", "multisine"), default=None)
        g["strategy"].add_argument("--controller", choices=CONTROLLERS, default=None)
        g["strategy"].add_argument("--params", choices=PARAMETRISATIONS, default=None)
        g["strategy"].add_argument("--estimator", choices=ESTIMATORS, default=None)
        g["strategy"].add_argument("--forgetting", type=number("--forgetting", float, 0.0, 1.0, closed=(False, True)),
                                   default=None, metavar="LAMBDA")
        g["strategy"].add_argument("--hold-compensation", choices=("on", "off"), default=None,
                                   help="'ctc' evaluated at the middle of each 10 ms hold (default on)")
        estimator_options(g["strategy"])
        g["scenario"].add_argument("--plant", choices=("jax", "mjx"), default="jax")
        g["performance"].add_argument("--unroll", action="store_true",
                                      help="write RK4's four stages out (GPU: about 1.6x faster, twice the compile "
                                           "time)")
        g["output"].add_argument("--dtype", choices=("float32", "float64"), default="float64")
        g["experiment"].add_argument("--seed", type=number("--seed", int, 0, 2**31, closed=(True, False)), default=0)
        g["output"].add_argument("--out", type=Path, default=Path(out), metavar="DIR")
        scenario_options(sub, g, scenario)
        return g

    sim = commands.add_parser("simulate", description=COMMANDS["simulate"])
    g = loop_options(sim, 10.0, "runs/simulate", "ideal")
    robot_option(g["experiment"])
    g["experiment"].add_argument("--com-error", type=number("--com-error", float, -0.9, 2.0), default=0.2,
                                 metavar="F", help="the true leg's CoM distances are off by this fraction")
    spread_options(g["experiment"], "the true leg's masses (inertias) are off by this fraction")
    g["experiment"].add_argument("--payload", type=number("--payload", float, 0.0, 1e3, closed=(True, False)),
                                 default=0.0, metavar="KG")
    g["experiment"].add_argument("--payload-time", type=seconds("--payload-time", closed=(True, True)), default=5.0,
                                 metavar="S")
    g["output"].add_argument("--animate", action="store_true",
                             help="also write DIR/leg.gif, the leg in motion (60 frames; about 30 s on a 2-core CPU)")

    mc = commands.add_parser("montecarlo", description=COMMANDS["montecarlo"])
    g = loop_options(mc, 5.0, "runs/montecarlo", "realistic")
    g["experiment"].add_argument("--legs", type=number("--legs", int, 0, 2**40), default=256, metavar="N")
    g["experiment"].add_argument("--spread", type=number("--spread", float, 0.0, 0.95, closed=(True, False)),
                                 default=0.2, metavar="F", help="CoM distances drawn uniformly within +-F of the "
                                                                "nominal leg's")
    spread_options(g["experiment"], "masses (inertia tensors) drawn within +-F of the nominal leg's")
    robot_option(g["experiment"])
    g["experiment"].add_argument("--tol", type=number("--tol", float, 0.0, 1.0), default=0.05, metavar="F",
                                 help="relative error on the well-determined directions under which a leg counts "
                                      "as converged")
    g["experiment"].add_argument("--cutoff", type=number("--cutoff", float, 0.0, 1.0), default=0.01, metavar="F",
                                 help="a direction of the parameters is well determined when its singular value "
                                      "over one period of the reference is at least F times the largest")
    g["experiment"].add_argument("--hold", type=seconds("--hold", closed=(True, True)), default=1.0, metavar="S",
                                 help="a converged leg's error stays below --tol for at least the run's last S "
                                      "seconds (default 1)")
    g["performance"].add_argument(
        "--chunk", type=number("--chunk", int, 0, 2**31, closed=(True, False)), default=0, metavar="N",
        help=f"legs per chunk (0: on a CPU, split into one device per core, up to {CPU_BLOCK} legs per "
             f"device; on a GPU --legs rounded up to a multiple of 128, at most {GPU_CHUNK})")
    g["performance"].add_argument("--time-chunk", type=seconds("--time-chunk", closed=(True, True)), default=0.0,
                                  metavar="S", help="simulated s per written piece, a multiple of 0.1 s (0: the "
                                                    "whole run)")
    g["performance"].add_argument(
        "--block", type=number("--block", int, 0, 2**31, closed=(True, False)), default=0, metavar="N",
        help="legs per vectorised block, a divisor of --chunk (0: chunk / devices); fix it for "
             "bit-identical results on any number of devices (float32 on a CPU: any number above one)")
    g["performance"].add_argument("--kernel", choices=("auto", "xla", "pallas"), default="auto",
                                  help="'pallas': each control step of a block of legs runs as a few Pallas kernels "
                                       "(GPU; the jax plant); 'xla': the vmapped loop; 'auto': 'pallas' where it "
                                       "applies, else 'xla' (a printed line says which and why)")
    g["processes"].add_argument("--coordinator", default=None, metavar="HOST:PORT",
                                help="process 0's address: every process of the run connects there")
    g["processes"].add_argument("--num-processes", type=number("--num-processes", int, 1, 2**20, closed=(True, True)),
                                default=None, metavar="N", help="processes of the run, all started alike")
    g["processes"].add_argument("--process-id", type=number("--process-id", int, 0, 2**20, closed=(True, True)),
                                default=None, metavar="I", help="this process, 0 to N - 1 (0 writes the results)")
    g["processes"].add_argument("--connect-timeout", type=number("--connect-timeout", int, 1, 86400,
                                                                  closed=(True, True)),
                                default=300, metavar="S", help="s to wait for every process to connect, and for a "
                                                               "silent one before the run stops (default 300)")

    tune = commands.add_parser("tune", description=COMMANDS["tune"])
    g = groups(tune)
    g["experiment"].add_argument("--legs", type=number("--legs", int, 0, 2**20), default=8, metavar="N",
                                 help="training legs")
    g["experiment"].add_argument("--iters", type=number("--iters", int, 0, 10**6, closed=(True, False)), default=30,
                                 metavar="K")
    g["experiment"].add_argument("--seed", type=number("--seed", int, 0, 2**31 - 1, closed=(True, False)), default=0)
    g["output"].add_argument("--out", type=Path, default=Path("runs/tune"), metavar="DIR")
    g["experiment"].add_argument("--duration", type=seconds("--duration"), default=2.0, metavar="S",
                                 help="training episode, simulated s")
    g["experiment"].add_argument("--heldout", type=number("--heldout", int, 0, 2**31), default=64, metavar="N",
                                 help="held-out legs for the before/after evaluation")
    g["experiment"].add_argument("--eval-duration", type=seconds("--eval-duration"), default=5.0, metavar="S")
    g["experiment"].add_argument("--hold", type=seconds("--hold", closed=(True, True)), default=1.0, metavar="S",
                                 help="held-out convergence: below --tol for at least the last S seconds")
    g["experiment"].add_argument("--lr", type=number("--lr", float, 0.0), default=0.02, help="Adam's learning rate")
    g["experiment"].add_argument("--spread", type=number("--spread", float, 0.0, 0.95, closed=(True, False)),
                                 default=0.3, metavar="F")
    spread_options(g["experiment"], "masses (inertia tensors) of the training and held-out legs within +-F")
    g["experiment"].add_argument("--tol", type=number("--tol", float, 0.0, 1.0), default=0.01, metavar="F",
                                 help="relative error under which a held-out leg counts as converged")
    g["output"].add_argument("--dtype", choices=("float32", "float64"), default="float64")
    g["strategy"].add_argument("--controller", choices=CONTROLLERS, default="ctc")
    g["strategy"].add_argument("--params", choices=PARAMETRISATIONS, default=None)
    robot_option(g["experiment"])
    g["strategy"].add_argument("--estimator", choices=ESTIMATORS, default="rls-sqrt")
    estimator_options(g["strategy"])
    scenario_options(tune, g, "sensor")
    return parser


def resolve(args) -> None:
    """Fill the options left unset from the preset, the scenario and the loop's defaults (in that order)."""
    from jaxleg._scenarios import preset, scenario

    chosen = preset(args.preset) if getattr(args, "preset", None) else None
    if chosen is not None:
        for name in ("trajectory", "controller", "estimator", "params", "forgetting"):
            if getattr(args, name) is None:
                setattr(args, name, getattr(chosen, name))
        if args.hold_compensation is None:
            args.hold_compensation = "on" if chosen.hold_compensation else "off"
        if args.scenario is None:
            args.scenario = chosen.scenario
    if getattr(args, "robot", None) is not None and args.params is None:
        args.params = "base"  # a robot's own: the CoM parametrisation is the leg's
    for name, value in LOOP_DEFAULTS.items():
        if hasattr(args, name) and getattr(args, name) is None:
            setattr(args, name, value)
    if args.scenario is None:
        args.scenario = args.scenario_default
    values = scenario(args.scenario)
    for name in SCENARIO_OPTIONS:
        if hasattr(args, name) and getattr(args, name) is None:
            setattr(args, name, getattr(values, name))
    args.noise_weight = chosen.noise_weight if chosen is not None else 1.0


def describe(args) -> str:
    """The scenario and the values that define a run, for the line printed above its numbers."""
    fixed = (f"scenario {args.scenario} (accel={args.accel}, noise {args.q_noise:g} rad / {args.qd_noise:g} rad/s, "
             f"damping {args.damping:g}, friction {args.friction:g}, sensor bias {args.sensor_bias:g} N m")
    spreads = (f", masses +-{args.mass_spread:.0%}, inertias +-{args.inertia_spread:.0%}"
               if hasattr(args, "mass_spread") else "")
    return fixed + spreads + ")" + (f", preset {args.preset}" if getattr(args, "preset", None) else "")


def print_deviations(args) -> None:
    from jaxleg._scenarios import preset
    if getattr(args, "preset", None):
        print(f"  preset {args.preset}: departs from the paper in")
        for line in preset(args.preset).deviations:
            print(f"    - {line}")


# the options that set each configuration field (ConfigError.field)
OPTIONS = {**{f"LoopConfig.{field}": "--" + field.replace("_", "-") for field in (
    "params", "controller", "estimator", "accel", "plant", "friction_columns", "hold_compensation")},
    **{f"MonteCarloConfig.{field}": "--" + field.replace("_", "-") for field in (
        "legs", "chunk", "time_chunk", "block", "hold", "kernel", "tol", "cutoff", "mass_spread", "inertia_spread")}}
