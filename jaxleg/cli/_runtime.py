"""What a command sets up before its work: JAX (dtype, cache, the CPU split), the processes of a run, the
output folder and its checks."""

from __future__ import annotations

import contextlib
import errno
import os
import sys
import tempfile
from pathlib import Path

from jaxleg.cli._options import fail

# With a size, JAX takes a file lock on the cache folder for every read and write (and evicts the least recently
# used entries past it). Without one it writes an entry in place, unlocked, and another process sharing the
# folder (the test workers, a notebook's kernel, a run's subprocesses) can read it half-written: twice here the
# reader crashed, a segmentation fault in compilation_cache.get_executable_and_time.
CACHE_MAX_BYTES = 8 * 2**30


def use_compilation_cache(jax, folder: Path, min_compile_s: float = 0.5) -> None:
    """JAX's persistent compilation cache in folder, locked (``CACHE_MAX_BYTES``), for programs that took at
    least min_compile_s to compile.

    An entry without its access-time file was written unlocked (by jaxleg before 2026-12-22) or cut short by a
    failed write (a full disk, a file-size limit: JAX writes the entry, then its access-time file). JAX never
    replaces an existing entry, a cut one only warns on every read, and its eviction reads every entry's
    access-time file (a missing one fails every later write): such entries are removed, under JAX's own lock,
    and their programs compile again.
    """
    import filelock
    folder.mkdir(parents=True, exist_ok=True)
    with filelock.FileLock(folder / ".lockfile", timeout=60):  # the lock jax._src.lru_cache holds to write
        for entry in folder.glob("*-cache"):  # JAX's names: KEY-cache, KEY-atime
            if not entry.with_name(entry.name[:-len("cache")] + "atime").exists():
                entry.unlink(missing_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_compile_s)
    jax.config.update("jax_compilation_cache_max_size", CACHE_MAX_BYTES)


def cpu_split() -> tuple[int | None, str]:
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


def setup_jax(dtype: str, split_cpu: bool = False):
    """JAX configured for a command: x64 for float64, the persistent compilation cache, and with
    split_cpu the CPU split into one device per core (``cpu_split``), where JAX has not started yet."""
    import jax
    jax.config.update("jax_enable_x64", dtype == "float64")
    if split_cpu:
        devices, _ = cpu_split()
        if devices is not None:
            try:
                jax.config.update("jax_num_cpu_devices", devices)
            except RuntimeError:  # JAX already started in this process (main() called from Python): keep its devices
                pass
    use_compilation_cache(jax, Path(os.environ.get("JAXLEG_CACHE_DIR", Path.home() / ".cache" / "jaxleg" / "jax")))
    return jax


CLUSTER_SIZES = ("SLURM_STEP_NUM_TASKS", "OMPI_COMM_WORLD_SIZE")  # a launcher's process count, as JAX detects it


def process_options(args) -> dict | None:
    """``jax.distributed.initialize``'s arguments: as --coordinator, --num-processes and --process-id say, or {}
    (JAX detects them) where a Slurm or Open MPI launch of several tasks is found; None for a single process."""
    given = {"--coordinator": args.coordinator, "--num-processes": args.num_processes,
             "--process-id": args.process_id}
    if all(v is None for v in given.values()):
        return {} if any(int(os.environ.get(name, "1") or 1) > 1 for name in CLUSTER_SIZES) else None
    missing = [flag for flag, value in given.items() if value is None]
    if missing:
        fail("montecarlo", missing[0], f"missing; expected all of {', '.join(given)} or none of them")
    host, _, port = args.coordinator.rpartition(":")
    if not (host and port.isdigit() and 0 < int(port) < 65536):
        fail("montecarlo", "--coordinator", f"{args.coordinator!r}; expected HOST:PORT, e.g. localhost:12345")
    if args.process_id >= args.num_processes:
        fail("montecarlo", "--process-id", f"{args.process_id}; expected 0 to --num-processes - 1 = "
              f"{args.num_processes - 1}")
    return dict(coordinator_address=args.coordinator, num_processes=args.num_processes, process_id=args.process_id)


def start_processes(jax, options: dict | None, args) -> None:
    """Join the run's other processes (``jax.distributed.initialize(**options)``), unless options is None."""
    if options is None:
        return
    import threading
    filter_runtime_log("this process" if args.process_id is None else f"process {args.process_id}")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")  # used only where the devices are CPUs
    hold_process_lock(args)
    if args.process_id == 0 and args.coordinator:
        check_port_free(args.coordinator)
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
        fail("montecarlo", "--coordinator", f"{message} ({type(error).__name__}: {str(error)[:300]})")
    finally:
        watchdog.cancel()


HELD = contextlib.ExitStack()  # locks this process keeps until it exits


def hold_process_lock(args) -> None:
    """Lock --out's ``.process-I.lock`` for this process's life: a second process given the same --process-id on
    the folder is refused before it joins (joining would end the running processes)."""
    from jaxleg import _folder
    if args.process_id is None:  # a launcher's task: its ids are distinct
        return
    try:
        HELD.enter_context(_folder.exclusive(args.out, f".process-{args.process_id}.lock"))
    except _folder.FolderError as error:
        if error.holder is None:
            fail("montecarlo", "--out", str(error))
        fail("montecarlo", "--process-id", f"{args.process_id}: a process given that id already runs on {args.out} "
              f"(pid {error.holder}); give every process of a run its own --process-id")


def check_port_free(coordinator: str) -> None:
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
            fail("montecarlo", "--coordinator", f"{coordinator}: port {port} is in use (another program, another "
                  "run, or a second process given --process-id 0); choose a free port")


def say(line: str) -> None:
    print(f"jaxleg montecarlo: {line}", file=sys.stderr, flush=True)


def end_together():
    """Every process of the run ends within a few seconds of a signal to one."""
    from jaxleg import _distributed
    return _distributed.end_together(say)


# Reads this process's stderr: drops what JAX's C++ runtime prints where a process of the run failed (its log
# lines, the stack of its abort) and says in one line what happened, once this process has ended.
LOG_FILTER = r"""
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


def filter_runtime_log(who: str) -> None:
    """Pass stderr through LOG_FILTER, a process of its own: it outlives an abort of this one (who: "process I",
    as its line names this one)."""
    import subprocess
    read, write = os.pipe()
    subprocess.Popen([sys.executable, "-c", LOG_FILTER, who], stdin=read, stdout=os.dup(2),
                     start_new_session=True)  # a Ctrl-C to the terminal's group does not end it before this one
    os.close(read)
    sys.stderr.flush()
    os.dup2(write, 2)
    os.close(write)


def check_out(command: str, out: Path) -> None:
    """The output folder exists or can be made, and a file can be written there: before any work."""
    if out.exists() and not out.is_dir():
        fail(command, "--out", f"{out} is a file; expected a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".probe."):
            pass
    except OSError as error:
        fail(command, "--out", f"cannot write to {out} ({error.strerror or error})")


def check_memory(command: str, option: str, need: int) -> None:
    from jaxleg.montecarlo import available_bytes
    have = available_bytes()
    if need > have:
        fail(command, option, f"the run needs at least {need / 2**30:.3g} GiB at once, more than the "
              f"{have / 2**30:.3g} GiB here")


def device_layout(jax, config) -> dict:
    """The devices, chunk and block a Monte Carlo runs on, and why that many devices: printed and recorded."""
    devices = jax.devices()
    split = "every local device"
    if devices[0].platform == "cpu":
        wanted, split = cpu_split()
        if wanted is not None and wanted != jax.local_device_count():  # setup_jax could not split: JAX had started
            split = "JAX's own: it had started before the command"
    return {"devices": len(devices), "platform": devices[0].platform, "devices_from": split,
            "chunk": config.execution.chunk, "block": config.block_on(len(devices)), "processes": jax.process_count()}
