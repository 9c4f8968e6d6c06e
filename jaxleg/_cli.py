"""Command line: ``python -m jaxleg {simulate,montecarlo,tune} ...``."""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from jaxleg._defaults import CONTROL_DT, CPU_BLOCK, GPU_CHUNK, auto_chunk
from jaxleg._io import write_atomic

COMMANDS = {"simulate": "one leg under the adaptive loop: computed torque + RLS",
            "montecarlo": "many perturbed legs under the loop: convergence statistics",
            "tune": "excitation, gains and estimator tuned by gradient descent (optax)"}
MAX_SECONDS = 1e6  # s, the longest simulated time an option takes (1e8 control steps)
# the options a scenario sets, and their LoopSettings / MonteCarloConfig names
SCENARIO_OPTIONS = ("accel", "q_noise", "qd_noise", "mass_spread", "inertia_spread", "damping", "friction",
                    "sensor_bias")
LOOP_DEFAULTS = dict(trajectory="multisine", controller="ctc", estimator="rls-sqrt", params="com", forgetting=1.0,
                     hold_compensation="on")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors that name the option, and no abbreviated options."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, allow_abbrev=False, **kwargs)

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _fail(command: str, option: str, message: str):
    """Exit as argparse does on a bad option: one line on stderr naming it, status 2."""
    message = " ".join(str(message).split())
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
        except (ValueError, OverflowError):
            raise argparse.ArgumentTypeError(f"{name} must be a {kind.__name__}, got {text!r}") from None
        if not (np.isfinite(value) and (low is None or lo_ok(value)) and (high is None or hi_ok(value))):
            raise argparse.ArgumentTypeError(f"{name} must lie in {interval}, got {text!r}")
        return value
    return parse


def _steps(command: str, option: str, seconds: float, period: float = CONTROL_DT) -> int:
    """seconds as a whole number of control periods; refused naming the option if it is not one."""
    steps = seconds / period
    if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
        _fail(command, option, f"{seconds!r} s is not a whole number of control periods ({period:g} s); "
              f"expected a multiple of {period:g} s")
    return int(round(steps))


def _version_line() -> str:
    """jaxleg's version and those of what its numbers depend on (``_versions``), for --version."""
    versions = _versions()
    jaxleg = versions.pop("jaxleg")
    found = [f"{name} {version or 'not installed'}" for name, version in versions.items()]
    return f"jaxleg {jaxleg} ({', '.join(found)})"


def _parser() -> argparse.ArgumentParser:
    from jaxleg._measurement import ACCELERATIONS
    from jaxleg._controllers import CONTROLLERS, PARAMETRISATIONS
    from jaxleg._estimators import ESTIMATORS
    from jaxleg._scenarios import PRESETS, SCENARIOS

    listing = "\n".join(f"  {name:12s}{what}" for name, what in COMMANDS.items())
    parser = _Parser(prog="jaxleg", formatter_class=argparse.RawDescriptionHelpFormatter,
                     description="Differentiable adaptive control of a 4-DoF robot leg.\n\ncommands (python -m "
                                 f"jaxleg COMMAND --help for each one's options):\n{listing}")
    parser.add_argument("--version", action="version", version=_version_line())
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND",
                                     help=", ".join(COMMANDS))
    seconds = lambda name, low=0.0, closed=(False, True): _number(name, float, low, MAX_SECONDS, closed=closed)

    def groups(sub) -> dict:
        """A command's option groups, in the order --help lists them."""
        return {name: sub.add_argument_group(title) for name, title in (
            ("experiment", "experiment"), ("strategy", "controller and estimator"),
            ("scenario", "scenario (sensors, population, plant)"),
            ("effects", "plant-only effects and sensors (all joints; default: the scenario's)"),
            ("output", "output and precision"), ("performance", "performance"),
            ("processes", "several processes (jax.distributed; on Slurm or Open MPI detected without these)"))}

    def estimator_options(g):
        g.add_argument("--p0", type=_number("--p0", float, 0.0), default=None, metavar="X",
                       help="initial covariance scale, or the gain of the gradient laws (default: the "
                            "estimator's, see jaxleg.DEFAULT_P0)")
        g.add_argument("--max-trace", type=_number("--max-trace", float, 0.0), default=np.inf, metavar="X",
                       help="cap on the covariance's trace (bounded-gain forgetting; default none)")
        g.add_argument("--friction-columns", action="store_true",
                       help="the estimator also fits viscous, Coulomb and offset torques per joint (12 columns); "
                            "computed torque compensates the estimated friction")

    def scenario_options(sub, g, default):
        g["scenario"].add_argument("--scenario", choices=tuple(SCENARIOS), default=None,
                                   help=f"sensors, population and plant-only effects (default {default}, or the "
                                        "preset's; the options below override its values: see jaxleg.SCENARIOS)")
        sub.set_defaults(scenario_default=default)
        g["scenario"].add_argument("--accel", choices=ACCELERATIONS, default=None,
                                   help="the regressor's acceleration (default: the scenario's)")
        for flag, unit in (("--damping", "N m s/rad"), ("--friction", "N m, Coulomb"),
                           ("--sensor-bias", "N m, on the torque the estimator sees"),
                           ("--q-noise", "rad, position measurement noise std"),
                           ("--qd-noise", "rad/s, velocity measurement noise std")):
            low = None if flag == "--sensor-bias" else 0.0
            g["effects"].add_argument(flag, type=_number(flag, float, low, closed=(True, False)), default=None,
                                      metavar="X", help=unit)
        g["effects"].add_argument("--armature", type=_number("--armature", float, 0.0, closed=(True, False)),
                                  default=0.0, metavar="X", help="kg m^2 (default 0)")

    def spread_options(g, what):
        for flag in ("--mass-spread", "--inertia-spread"):
            g.add_argument(flag, type=_number(flag, float, 0.0, 0.95, closed=(True, False)), default=None,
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
        g["strategy"].add_argument("--forgetting", type=_number("--forgetting", float, 0.0, 1.0, closed=(False, True)),
                                   default=None, metavar="LAMBDA")
        g["strategy"].add_argument("--hold-compensation", choices=("on", "off"), default=None,
                                   help="'ctc' evaluated at the middle of each 10 ms hold (default on)")
        estimator_options(g["strategy"])
        g["scenario"].add_argument("--plant", choices=("jax", "mjx"), default="jax")
        g["performance"].add_argument("--unroll", action="store_true",
                                      help="write RK4's four stages out (GPU: about 1.6x faster, twice the compile "
                                           "time)")
        g["output"].add_argument("--dtype", choices=("float32", "float64"), default="float64")
        g["experiment"].add_argument("--seed", type=_number("--seed", int, 0, 2**31, closed=(True, False)), default=0)
        g["output"].add_argument("--out", type=Path, default=Path(out), metavar="DIR")
        scenario_options(sub, g, scenario)
        return g

    sim = commands.add_parser("simulate", description=COMMANDS["simulate"])
    g = loop_options(sim, 10.0, "runs/simulate", "ideal")
    g["experiment"].add_argument("--com-error", type=_number("--com-error", float, -0.9, 2.0), default=0.2,
                                 metavar="F", help="the true leg's CoM distances are off by this fraction")
    spread_options(g["experiment"], "the true leg's masses (inertias) are off by this fraction")
    g["experiment"].add_argument("--payload", type=_number("--payload", float, 0.0, 1e3, closed=(True, False)),
                                 default=0.0, metavar="KG")
    g["experiment"].add_argument("--payload-time", type=seconds("--payload-time", closed=(True, True)), default=5.0,
                                 metavar="S")
    g["output"].add_argument("--animate", action="store_true",
                             help="also write DIR/leg.gif, the leg in motion (60 frames; about 30 s on a 2-core CPU)")

    mc = commands.add_parser("montecarlo", description=COMMANDS["montecarlo"])
    g = loop_options(mc, 5.0, "runs/montecarlo", "realistic")
    g["experiment"].add_argument("--legs", type=_number("--legs", int, 0, 2**40), default=256, metavar="N")
    g["experiment"].add_argument("--spread", type=_number("--spread", float, 0.0, 0.95, closed=(True, False)),
                                 default=0.2, metavar="F", help="CoM distances drawn uniformly within +-F of the "
                                                                "nominal leg's")
    spread_options(g["experiment"], "masses (inertia tensors) drawn within +-F of the nominal leg's")
    g["experiment"].add_argument("--tol", type=_number("--tol", float, 0.0, 1.0), default=0.05, metavar="F",
                                 help="relative error on the well-determined directions under which a leg counts "
                                      "as converged")
    g["experiment"].add_argument("--cutoff", type=_number("--cutoff", float, 0.0, 1.0), default=0.01, metavar="F",
                                 help="a direction of the parameters is well determined when its singular value "
                                      "over one period of the reference is at least F times the largest")
    g["experiment"].add_argument("--hold", type=seconds("--hold", closed=(True, True)), default=1.0, metavar="S",
                                 help="a converged leg's error stays below --tol for at least the run's last S "
                                      "seconds (default 1)")
    g["performance"].add_argument(
        "--chunk", type=_number("--chunk", int, 0, 2**31, closed=(True, False)), default=0, metavar="N",
        help=f"legs per chunk (0: on a CPU, split into one device per core, up to {CPU_BLOCK} legs per "
             f"device; on a GPU --legs rounded up to a multiple of 128, at most {GPU_CHUNK})")
    g["performance"].add_argument("--time-chunk", type=seconds("--time-chunk", closed=(True, True)), default=0.0,
                                  metavar="S", help="simulated s per written piece, a multiple of 0.1 s (0: the "
                                                    "whole run)")
    g["performance"].add_argument(
        "--block", type=_number("--block", int, 0, 2**31, closed=(True, False)), default=0, metavar="N",
        help="legs per vectorised block, a divisor of --chunk (0: chunk / devices); fix it for "
             "bit-identical results on any number of devices (float32 on a CPU: any number above one)")
    g["performance"].add_argument("--kernel", choices=("auto", "xla", "pallas"), default="auto",
                                  help="'pallas': each control step of a block of legs runs as a few Pallas kernels "
                                       "(GPU; the jax plant); 'xla': the vmapped loop; 'auto': 'pallas' where it "
                                       "applies, else 'xla' (a printed line says which and why)")
    g["processes"].add_argument("--coordinator", default=None, metavar="HOST:PORT",
                                help="process 0's address: every process of the run connects there")
    g["processes"].add_argument("--num-processes", type=_number("--num-processes", int, 1, 2**20, closed=(True, True)),
                                default=None, metavar="N", help="processes of the run, all started alike")
    g["processes"].add_argument("--process-id", type=_number("--process-id", int, 0, 2**20, closed=(True, True)),
                                default=None, metavar="I", help="this process, 0 to N - 1 (0 writes the results)")
    g["processes"].add_argument("--connect-timeout", type=_number("--connect-timeout", int, 1, 86400,
                                                                  closed=(True, True)),
                                default=300, metavar="S", help="s to wait for every process to connect, and for a "
                                                               "silent one before the run stops (default 300)")

    tune = commands.add_parser("tune", description=COMMANDS["tune"])
    g = groups(tune)
    g["experiment"].add_argument("--legs", type=_number("--legs", int, 0, 2**20), default=8, metavar="N",
                                 help="training legs")
    g["experiment"].add_argument("--iters", type=_number("--iters", int, 0, 10**6, closed=(True, False)), default=30,
                                 metavar="K")
    g["experiment"].add_argument("--seed", type=_number("--seed", int, 0, 2**31 - 1, closed=(True, False)), default=0)
    g["output"].add_argument("--out", type=Path, default=Path("runs/tune"), metavar="DIR")
    g["experiment"].add_argument("--duration", type=seconds("--duration"), default=2.0, metavar="S",
                                 help="training episode, simulated s")
    g["experiment"].add_argument("--heldout", type=_number("--heldout", int, 0, 2**31), default=64, metavar="N",
                                 help="held-out legs for the before/after evaluation")
    g["experiment"].add_argument("--eval-duration", type=seconds("--eval-duration"), default=5.0, metavar="S")
    g["experiment"].add_argument("--hold", type=seconds("--hold", closed=(True, True)), default=1.0, metavar="S",
                                 help="held-out convergence: below --tol for at least the last S seconds")
    g["experiment"].add_argument("--lr", type=_number("--lr", float, 0.0), default=0.02, help="Adam's learning rate")
    g["experiment"].add_argument("--spread", type=_number("--spread", float, 0.0, 0.95, closed=(True, False)),
                                 default=0.3, metavar="F")
    spread_options(g["experiment"], "masses (inertia tensors) of the training and held-out legs within +-F")
    g["experiment"].add_argument("--tol", type=_number("--tol", float, 0.0, 1.0), default=0.01, metavar="F",
                                 help="relative error under which a held-out leg counts as converged")
    g["output"].add_argument("--dtype", choices=("float32", "float64"), default="float64")
    g["strategy"].add_argument("--controller", choices=CONTROLLERS, default="ctc")
    g["strategy"].add_argument("--params", choices=PARAMETRISATIONS, default="com")
    g["strategy"].add_argument("--estimator", choices=ESTIMATORS, default="rls-sqrt")
    estimator_options(g["strategy"])
    scenario_options(tune, g, "sensor")
    return parser


def _resolve(args) -> None:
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


def _versions() -> dict:
    """The installed versions of what the numbers depend on (None: not installed), without importing them;
    jaxleg's is the running source's (also when it runs from a checkout on PYTHONPATH, not installed)."""
    import importlib.metadata as md

    from jaxleg._version import __version__
    out = {"jax": md.version("jax"), "jaxlib": md.version("jaxlib"), "jaxleg": __version__}
    for name in ("mujoco", "mujoco-mjx"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


def _cpu_split() -> tuple[int | None, str]:
    """How many JAX devices the CPU is split into (None: JAX's choice), and why, before JAX starts.

    One device per core the process may run on, unless the user chose: JAX_NUM_CPU_DEVICES, or
    XLA_FLAGS' --xla_force_host_platform_device_count. The vmapped Monte Carlo shards its legs
    over the devices, so on a 2-core laptop this doubles its speed (benchmarks/README.md).
    """
    if "JAX_NUM_CPU_DEVICES" in os.environ:
        return None, f"JAX_NUM_CPU_DEVICES={os.environ['JAX_NUM_CPU_DEVICES']}"
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return None, "XLA_FLAGS' --xla_force_host_platform_device_count"
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return cores, "one per core (set JAX_NUM_CPU_DEVICES to choose)"


def _setup_jax(dtype: str, split_cpu: bool = False):
    """JAX configured for a command: x64 for float64, the persistent compilation cache, and with
    split_cpu the CPU split into one device per core (``_cpu_split``), where JAX has not started yet."""
    import jax
    jax.config.update("jax_enable_x64", dtype == "float64")
    if split_cpu:
        devices, _ = _cpu_split()
        if devices is not None:
            try:
                jax.config.update("jax_num_cpu_devices", devices)
            except RuntimeError:  # JAX already started in this process (main() called from Python): keep its devices
                pass
    cache = Path(os.environ.get("JAXLEG_CACHE_DIR", Path.home() / ".cache" / "jaxleg" / "jax"))
    jax.config.update("jax_compilation_cache_dir", str(cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return jax


CLUSTER_SIZES = ("SLURM_STEP_NUM_TASKS", "OMPI_COMM_WORLD_SIZE")  # a launcher's process count, as JAX detects it


def _process_options(args) -> dict | None:
    """``jax.distributed.initialize``'s arguments: as --coordinator, --num-processes and --process-id say, or {}
    (JAX detects them) where a Slurm or Open MPI launch of several tasks is found; None for a single process."""
    given = {"--coordinator": args.coordinator, "--num-processes": args.num_processes,
             "--process-id": args.process_id}
    if all(v is None for v in given.values()):
        return {} if any(int(os.environ.get(name, "1") or 1) > 1 for name in CLUSTER_SIZES) else None
    missing = [flag for flag, value in given.items() if value is None]
    if missing:
        _fail("montecarlo", missing[0], f"missing; expected all of {', '.join(given)} or none of them")
    host, _, port = args.coordinator.rpartition(":")
    if not (host and port.isdigit() and 0 < int(port) < 65536):
        _fail("montecarlo", "--coordinator", f"{args.coordinator!r}; expected HOST:PORT, e.g. localhost:12345")
    if args.process_id >= args.num_processes:
        _fail("montecarlo", "--process-id", f"{args.process_id}; expected 0 to --num-processes - 1 = "
              f"{args.num_processes - 1}")
    return dict(coordinator_address=args.coordinator, num_processes=args.num_processes, process_id=args.process_id)


def _start_processes(jax, options: dict | None, args) -> None:
    """Join the run's other processes (``jax.distributed.initialize(**options)``), unless options is None."""
    if options is None:
        return
    import threading
    _filter_runtime_log("this process" if args.process_id is None else f"process {args.process_id}")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")  # used only where the devices are CPUs
    _hold_process_lock(args)
    if args.process_id == 0 and args.coordinator:
        _check_port_free(args.coordinator)
    where = args.coordinator or "the launcher's coordinator"
    message = (f"process {args.process_id} could not join the run at {where} within --connect-timeout "
               f"{args.connect_timeout} s; start every process with the same --coordinator and --num-processes, "
               "and each with its own --process-id")

    def give_up():  # JAX's runtime aborts the process on its own timeout, with a C++ stack: say why first
        print(f"jaxleg montecarlo: error: argument --coordinator: {message}", file=sys.stderr, flush=True)
        os._exit(2)
    watchdog = threading.Timer(args.connect_timeout, give_up)
    watchdog.daemon = True
    watchdog.start()
    try:
        jax.distributed.initialize(**options, initialization_timeout=args.connect_timeout + 60,
                                   heartbeat_timeout_seconds=args.connect_timeout)
    except Exception as error:  # a refused or malformed address
        _fail("montecarlo", "--coordinator", f"{message} ({type(error).__name__}: {str(error)[:300]})")
    finally:
        watchdog.cancel()


_HELD = contextlib.ExitStack()  # locks this process keeps until it exits


def _hold_process_lock(args) -> None:
    """Lock --out's ``.process-I.lock`` for this process's life: a second process given the same --process-id on
    the folder is refused before it joins (joining would end the running processes)."""
    from jaxleg import _folder
    if args.process_id is None:  # a launcher's task: its ids are distinct
        return
    try:
        _HELD.enter_context(_folder.exclusive(args.out, f".process-{args.process_id}.lock"))
    except _folder.FolderError as error:
        if error.holder is None:
            _fail("montecarlo", "--out", str(error))
        _fail("montecarlo", "--process-id", f"{args.process_id}: a process given that id already runs on {args.out} "
              f"(pid {error.holder}); give every process of a run its own --process-id")


def _check_port_free(coordinator: str) -> None:
    """Process 0 serves the run at --coordinator's port: refuse at once where another program holds it (JAX's
    runtime would crash, or join another run's processes)."""
    import socket
    port = coordinator.rpartition(":")[2]
    if not port.isdigit():
        return  # JAX's own check names a malformed address
    try:
        with socket.socket(socket.AF_INET6) as probe:
            probe.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 0)
            probe.bind(("::", int(port)))
    except OSError as error:
        if error.errno == errno.EADDRINUSE:
            _fail("montecarlo", "--coordinator", f"{coordinator}: port {port} is in use (another program, another "
                  "run, or a second process given --process-id 0); choose a free port")


def _say(line: str) -> None:
    print(f"jaxleg montecarlo: {line}", file=sys.stderr, flush=True)


def _end_together():
    """Every process of the run ends within a few seconds of a signal to one."""
    from jaxleg import _distributed
    return _distributed.end_together(_say)


# Reads this process's stderr: drops what JAX's C++ runtime prints where a process of the run failed (its log
# lines, the stack of its abort) and says in one line what happened, once this process has ended.
_LOG_FILTER = r"""
import re, sys
failure = re.compile(rb"^(F\d{4} |[EW]\d{4} .*(coordination|Polled an error|barrier|preemption|heartbeat)|"
                     rb"\*\*\* Check failure|terminate called)")
dropping = said = False
for line in sys.stdin.buffer:
    dropping = dropping or bool(failure.match(line))
    if dropping and not line.startswith(b"jaxleg "):
        continue
    said = dropping
    sys.stdout.buffer.write(line)
    sys.stdout.flush()
if dropping and not said:
    print(f"jaxleg montecarlo: {sys.argv[1]} was ended by JAX's runtime: another process of the run stopped "
          "(killed, or it failed: see its output), or the coordinator is gone; the folder is resumable: start the "
          "same commands again", flush=True)
"""


def _filter_runtime_log(who: str) -> None:
    """Pass stderr through _LOG_FILTER, a process of its own: it outlives an abort of this one (who: "process I",
    as its line names this one)."""
    import subprocess
    read, write = os.pipe()
    subprocess.Popen([sys.executable, "-c", _LOG_FILTER, who], stdin=read, stdout=os.dup(2),
                     start_new_session=True)  # a Ctrl-C to the terminal's group does not end it before this one
    os.close(read)
    sys.stderr.flush()
    os.dup2(write, 2)
    os.close(write)


def _check_out(command: str, out: Path) -> None:
    """The output folder exists or can be made, and a file can be written there: before any work."""
    if out.exists() and not out.is_dir():
        _fail(command, "--out", f"{out} is a file; expected a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".probe."):
            pass
    except OSError as error:
        _fail(command, "--out", f"cannot write to {out} ({error.strerror or error})")


def _check_memory(command: str, option: str, need: int) -> None:
    from jaxleg.montecarlo import available_bytes
    have = available_bytes()
    if need > have:
        _fail(command, option, f"the run needs at least {need / 2**30:.3g} GiB at once, more than the "
              f"{have / 2**30:.3g} GiB here")


def _loop_config(jaxleg, args, n_steps: int):
    config = jaxleg.LoopConfig(params=args.params, controller=args.controller, estimator=args.estimator,
                               accel=args.accel, n_steps=n_steps, plant=getattr(args, "plant", "jax"),
                               hold_compensation=getattr(args, "hold_compensation", "on") == "on",
                               friction_columns=args.friction_columns)
    try:
        return config.validate()
    except ValueError as error:
        _fail(args.command, _OPTIONS.get(getattr(error, "field", None), "--estimator"), str(error))


def _settings(jaxleg, args, dtype, **extra):
    effects = jaxleg.PlantEffects.none(dtype, damping=args.damping, friction=args.friction,
                                       armature=args.armature, sensor_bias=args.sensor_bias)
    return jaxleg.LoopSettings.default(dtype, p0=_p0(jaxleg, args), max_trace=args.max_trace,
                                       forgetting=getattr(args, "forgetting", 1.0), noise_weight=args.noise_weight,
                                       q_noise=args.q_noise, qd_noise=args.qd_noise, effects=effects, **extra)


def _p0(jaxleg, args) -> float:
    return jaxleg.DEFAULT_P0[args.estimator] if args.p0 is None else args.p0


def _describe(args) -> str:
    """The scenario and the values that define a run, for the line printed above its numbers."""
    fixed = (f"scenario {args.scenario} (accel={args.accel}, noise {args.q_noise:g} rad / {args.qd_noise:g} rad/s, "
             f"damping {args.damping:g}, friction {args.friction:g}, sensor bias {args.sensor_bias:g} N m")
    spreads = (f", masses +-{args.mass_spread:.0%}, inertias +-{args.inertia_spread:.0%}"
               if hasattr(args, "mass_spread") else "")
    return fixed + spreads + ")" + (f", preset {args.preset}" if getattr(args, "preset", None) else "")


def _print_deviations(args) -> None:
    from jaxleg._scenarios import preset
    if getattr(args, "preset", None):
        print(f"  preset {args.preset}: departs from the paper in")
        for line in preset(args.preset).deviations:
            print(f"    - {line}")


def _true_leg(jaxleg, p_nom, args):
    """simulate's plant: CoM distances off by --com-error, masses and inertias by the scenario's spreads."""
    return p_nom.replace(com=p_nom.com.at[:, 2].multiply(1.0 + args.com_error),
                         mass=p_nom.mass * (1.0 + args.mass_spread),
                         inertia=p_nom.inertia * (1.0 + args.inertia_spread))


def simulate(args) -> dict:
    _resolve(args)
    _check_out("simulate", args.out)
    n_steps = _steps("simulate", "--duration", args.duration)
    jax = _setup_jax(args.dtype)
    import jax.numpy as jnp

    import jaxleg

    dtype = jnp.dtype(args.dtype)
    config = _loop_config(jaxleg, args, n_steps)
    n_params = 5 if args.params == "com" else 20
    _check_memory("simulate", "--duration", n_steps * (40 + 4 * n_params) * dtype.itemsize)
    p_nom = jax.tree.map(lambda x: x.astype(dtype), jaxleg.LegParams.default())
    p_true = _true_leg(jaxleg, p_nom, args)
    ref = _reference(jaxleg, args.trajectory, args.duration, dtype)
    settings = _settings(jaxleg, args, dtype, payload_mass=args.payload,
                         payload_time=args.payload_time if args.payload > 0 else np.inf)
    key = jax.random.key(args.seed)
    mjx_model = jaxleg.mjx_base_model(p_nom, config) if args.plant == "mjx" else None
    operands = (p_true, p_nom, ref, settings, key, None, mjx_model)

    start = time.perf_counter()
    compiled = jaxleg.rollout.lower(config, *operands, unroll=args.unroll).compile(jaxleg.compiler_options())
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    log = jax.block_until_ready(compiled(*operands))
    run_s = time.perf_counter() - start
    log = jax.tree.map(np.asarray, log)

    last = min(len(log.t), int(round(2.0 / config.control_dt)))
    tracking = float(np.sqrt(np.mean((log.q - log.q_ref)[-last:] ** 2)))
    n = 5 if args.params == "com" else 20
    final = float(np.linalg.norm(log.theta_hat[-1, :n] - log.theta_true[-1, :n]) / np.linalg.norm(log.theta_true[-1, :n]))
    com = np.asarray(jaxleg.com_distances(args.params, p_nom, log.theta_hat[-1]))
    com_error_mm = (1e3 * np.abs(com - np.asarray(p_true.com[:, 2]))).tolist()
    summary = {
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "scenario": args.scenario,
        "final_rel_error": final,
        "final_rel_error_identifiable": float(log.rel_error[-1]),
        "com_distance_error_mm": com_error_mm,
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

    from jaxleg import plotting
    names = list(jaxleg.COM_NAMES) if args.params == "com" else None
    fig = plotting.summary_figure(log, names)
    plotting.save(fig, out / "simulate.png")
    if args.animate:
        plotting.animate(log, jax.tree.map(np.asarray, p_true), out / "leg.gif")

    print(f"jaxleg simulate: {args.controller} + {args.estimator} ({args.params}, {args.plant} plant"
          f"{', friction columns' if args.friction_columns else ''}), {args.trajectory}, {args.duration:g} s, "
          f"CoM error {args.com_error:+.0%}, {args.dtype} on {summary['device']}")
    print(f"  {_describe(args)}")
    _print_deviations(args)
    print(f"  final relative parameter error {final:.3e} (identifiable {summary['final_rel_error_identifiable']:.3e})")
    print(f"  CoM distance error             {com_error_mm[0]:.3g} mm (upper), {com_error_mm[1]:.3g} mm (lower)")
    print(f"  tracking RMS over the last 2 s  {tracking:.3e} rad{'  DIVERGED' if summary['diverged'] else ''}")
    print(f"  compile {compile_s:.2f} s, run {run_s:.3f} s, {summary['plant_steps_per_s']:.3g} plant steps/s")
    print(f"  wrote {out}/log.npz, summary.json, simulate.png{', leg.gif' if args.animate else ''}")
    return summary


def _reference(jaxleg, name, duration, dtype):
    return (jaxleg.default_multisine(dtype=dtype) if name == "multisine"
            else jaxleg.default_quintic(duration, dtype=dtype))


def _layout(jax, config) -> dict:
    """The devices, chunk and block a Monte Carlo runs on, and why that many devices: printed and recorded."""
    devices = jax.devices()
    split = "every local device"
    if devices[0].platform == "cpu":
        wanted, split = _cpu_split()
        if wanted is not None and wanted != jax.local_device_count():  # _setup_jax could not split: JAX had started
            split = "JAX's own: it had started before the command"
    return {"devices": len(devices), "platform": devices[0].platform, "devices_from": split, "chunk": config.execution.chunk,
            "block": config.block_on(len(devices)),
            "processes": jax.process_count()}


# the options that set each configuration field (ConfigError.field)
_OPTIONS = {**{f"LoopConfig.{field}": "--" + field.replace("_", "-") for field in (
    "params", "controller", "estimator", "accel", "plant", "friction_columns", "hold_compensation")},
    **{f"MonteCarloConfig.{field}": "--" + field.replace("_", "-") for field in (
        "legs", "chunk", "time_chunk", "block", "hold", "kernel", "tol", "cutoff", "mass_spread", "inertia_spread")}}


def _monte_carlo_config(jaxleg, args, legs, chunk, tol, n_steps, seed):
    from jaxleg import montecarlo
    loop = _loop_config(jaxleg, args, n_steps)
    return montecarlo.MonteCarloConfig.make(
        loop, legs=legs, spread=args.spread, tol=tol, chunk=chunk, seed=seed,
        time_chunk=_steps(args.command, "--time-chunk", getattr(args, "time_chunk", 0.0)),
        block=getattr(args, "block", 0), mass_spread=args.mass_spread, inertia_spread=args.inertia_spread,
        kernel=getattr(args, "kernel", "auto"), unroll=getattr(args, "unroll", False),
        hold=_steps(args.command, "--hold", args.hold), cutoff=getattr(args, "cutoff", 0.01), scenario=args.scenario)


def _pick_kernel(command, config, p_nom, reference, settings):
    """config with its kernel chosen (``kernel_choice``), the choice printed in one line."""
    from jaxleg import montecarlo
    kernel, reason = montecarlo.kernel_choice(config, p_nom, reference, settings)
    names = {"xla": "the vmapped loop", "pallas": "Pallas kernels"}
    why = "as --kernel asked" if config.execution.kernel != "auto" else (reason or "it applies here")
    print(f"jaxleg {command}: kernel {kernel} ({names[kernel]}): {why}", flush=True)
    return config.replace(kernel=kernel)


def _run(command, run, *args, **kwargs):
    """run(...), its refusals turned into the one-line error of the option they concern."""
    from jaxleg._distributed import ProcessMismatch
    from jaxleg._folder import FolderError
    try:
        return run(*args, **kwargs)
    except FolderError as error:
        _fail(command, "--out", str(error))
    except ProcessMismatch as error:
        _fail(command, "--process-id", str(error))
    except ValueError as error:
        if getattr(error, "field", None) in _OPTIONS:
            _fail(command, _OPTIONS[error.field], str(error))
        raise


def montecarlo(args) -> dict:
    _resolve(args)
    process_options = _process_options(args)
    _check_out("montecarlo", args.out)
    n_steps = _steps("montecarlo", "--duration", args.duration)
    jax = _setup_jax(args.dtype, split_cpu=True)
    _start_processes(jax, process_options, args)
    if process_options is None:
        return _montecarlo(args, jax, n_steps, None)
    ending = _end_together()
    try:
        _montecarlo(args, jax, n_steps, ending)
    except SystemExit as refused:  # its one line said why
        ending.leave(refused.code if isinstance(refused.code, int) else 1)
    ending.leave(0)


def _montecarlo(args, jax, n_steps: int, ending) -> dict:
    """The run, its summary and its report, once the processes (if several, ``ending`` their end) have joined."""
    import jax.numpy as jnp

    import jaxleg
    from jaxleg import montecarlo

    dtype = jnp.dtype(args.dtype)
    p_nom = jax.tree.map(lambda x: x.astype(dtype), jaxleg.LegParams.default())
    chunk = args.chunk or auto_chunk(args.legs, jax.default_backend(), jax.device_count())
    config = _monte_carlo_config(jaxleg, args, args.legs, chunk, args.tol, n_steps, args.seed)
    _run("montecarlo", config.validate)
    settings = _settings(jaxleg, args, dtype)
    ref = _reference(jaxleg, args.trajectory, args.duration, dtype)
    config = _pick_kernel("montecarlo", config, p_nom, ref, settings)
    layout = _layout(jax, config)
    processes = f" in {layout['processes']} processes" if layout["processes"] > 1 else ""
    print(f"jaxleg montecarlo: {layout['devices']} {layout['platform']} device(s){processes} "
          f"({layout['devices_from']}), chunks of {layout['chunk']} legs, {layout['block']} legs per device",
          flush=True)
    summary_of = lambda stats, timing: {**montecarlo.summarise(
        stats, config, settings, timing, _versions(), montecarlo.read_well_determined(args.out), p_nom),
        "layout": layout}
    written = {}

    def finish(stats, timing):  # process 0, the folder still locked: no second run interleaves with these files
        from jaxleg import plotting
        written["summary"] = summary = summary_of(stats, timing)
        write_atomic(args.out / "summary.json", lambda f: f.write(json.dumps(summary, indent=2).encode()))
        plotting.save(plotting.monte_carlo_figure(stats, config), args.out / "montecarlo.png")
    try:
        stats, timing = _run("montecarlo", montecarlo.run_monte_carlo, config, p_nom, ref, settings, args.out,
                             finish=finish)
    except Exception as error:  # past the checks, a failure of one process of several is a collective's
        if ending is None:
            raise
        if ending.stopping.wait(3.0):  # a signal to this process broke the collective: its thread ends it
            time.sleep(60.0)
        _say(f"process {jax.process_index()}: the run failed ({type(error).__name__}: "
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
    print(f"jaxleg montecarlo: {args.legs} legs, CoM spread +-{args.spread:.0%}, {args.duration:g} s, "
          f"{args.controller} + {args.estimator} ({args.params}, {args.trajectory}, {args.plant} plant"
          f"{', friction columns' if args.friction_columns else ''}), {args.dtype} on {', '.join(summary['devices'])}")
    print(f"  {_describe(args)}")
    _print_deviations(args)
    print(f"  throughput {rate:.3g} leg plant steps/s, compile {timing['compile_s']:.1f} s, "
          f"run {timing['run_s']:.1f} s" if rate else "  (no plant steps were timed)")
    print(montecarlo.format_summary(summary))
    if summary["converged_at_start"] > 0:
        print(f"  warning: {summary['converged_at_start']:.1%} of the legs are within --tol {args.tol:g} at t = 0: "
              "the tolerance is looser than the perturbation, so their convergence says nothing", file=sys.stderr)
    print(f"  wrote {args.out}/summary.json, legs.npz, montecarlo.png and {-(-args.legs // config.chunk)} chunk files")
    return summary


def tune(args) -> dict:
    _resolve(args)
    _check_out("tune", args.out)
    train_steps = _steps("tune", "--duration", args.duration)
    eval_steps = _steps("tune", "--eval-duration", args.eval_duration)
    jax = _setup_jax(args.dtype, split_cpu=True)
    import jax.numpy as jnp

    import jaxleg

    dtype = jnp.dtype(args.dtype)
    p_nom = jax.tree.map(lambda x: x.astype(dtype), jaxleg.LegParams.default())
    ref0 = jaxleg.default_multisine(dtype=dtype)
    settings0 = _settings(jaxleg, args, dtype)
    eval_loop = _loop_config(jaxleg, args, eval_steps)
    config = jaxleg.TuneConfig(loop=eval_loop._replace(n_steps=train_steps))
    legs, keys = jaxleg.tuning_legs(p_nom, args.legs, args.spread, args.seed, mass_spread=args.mass_spread,
                                    inertia_spread=args.inertia_spread)
    start = time.perf_counter()
    print(f"jaxleg tune: {args.controller} + {args.estimator} ({args.params}), {args.legs} training legs, "
          f"{args.duration:g} s episodes, {args.iters} Adam steps, "
          f"{args.dtype} on {jax.devices()[0].device_kind}")
    print(f"  {_describe(args)}")
    result = jaxleg.tune(config, p_nom, ref0, settings0, legs, keys, iters=args.iters, learning_rate=args.lr)
    grad_error = jaxleg.grad_check(config, p_nom, ref0, settings0, legs, keys)
    info_config = config._replace(loss="information")
    info = jaxleg.tune(info_config, p_nom, ref0, settings0, legs, keys, iters=args.iters, learning_rate=args.lr)
    tune_s = time.perf_counter() - start

    variants = {
        "before": (ref0, settings0),
        "after": (result.reference, result.settings),
        "quintic": (jaxleg.default_quintic(args.eval_duration, dtype=dtype), settings0),
        "information": (info.reference, settings0),
    }
    mc = _monte_carlo_config(jaxleg, args, args.heldout, args.heldout, args.tol, eval_steps, args.seed + 1)
    mc = _pick_kernel("tune", mc, p_nom, ref0, settings0)
    heldout, stats_of = _run("tune", jaxleg.evaluate_heldout, mc, p_nom, variants, args.out)

    as_list = lambda x: np.asarray(x).tolist()
    describe = lambda ref, st: {"sin_coef": as_list(ref.sin_coef), "cos_coef": as_list(ref.cos_coef),
                                "kp": as_list(st.gains.kp), "kd": as_list(st.gains.kd),
                                "forgetting": float(st.estimator.forgetting), "p0": float(st.estimator.p0)}
    summary = {
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "scenario": args.scenario,
        "loss_initial": float(result.losses[0]), "loss_final": float(np.min(result.losses)),  # the returned iterate
        "loss_history": as_list(result.losses), "grad_check_rel_error": grad_error,
        "tuned": describe(result.reference, result.settings),
        "information": {"loss_initial": float(info.losses[0]), "loss_final": float(np.min(info.losses)),
                        "reference": describe(info.reference, settings0)},
        "heldout": heldout,
        "heldout_seed": args.seed + 1, "training_seed": args.seed, "tune_s": tune_s,
        "versions": _versions(), "device": str(jax.devices()[0].device_kind), "dtype": args.dtype,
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


_WRITE_FAILURES = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT, errno.EISDIR, errno.EROFS, errno.EACCES)


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        {"simulate": simulate, "montecarlo": montecarlo, "tune": tune}[args.command](args)
    except OSError as error:  # a full disk, a file-size limit, an output file replaced by a folder
        target = error.filename2 or error.filename  # write_atomic names the file a failed write was for
        inside = target is not None and args.out.resolve() in Path(target).resolve().parents
        if error.errno not in _WRITE_FAILURES or not inside:
            raise
        _fail(args.command, "--out", f"cannot write {target} ({error.strerror}); every file written before is whole "
              "(each is written to a temporary file, then renamed): free the space or mend the path and run the "
              "same command again")
    return 0


if __name__ == "__main__":
    sys.exit(main())
