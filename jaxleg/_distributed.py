"""The Monte Carlo across processes, on JAX's multi-controller runtime (``jax.distributed``).

Every process runs the same program on a mesh of all processes' devices and
feeds the legs of its own devices; the results are gathered to every process
(``process_allgather``) and one process, process 0, writes the folder. With one
process each helper is the plain single-process operation.
"""

from __future__ import annotations

import collections
import contextlib
import json
import os
import signal
import socket
import sys
import threading
import time
from typing import Callable, NamedTuple

import jax
import numpy as np

CPU_COLLECTIVES = ("gloo", "mpi")


class ProcessMismatch(ValueError):
    """The processes of one run were not started alike (the message names the process and the fields)."""


def lead() -> bool:
    """This process writes the output (process 0, or the only one)."""
    return jax.process_index() == 0


def check_runtime() -> None:
    """Several processes need as many devices each (ProcessMismatch) and, on CPUs, cross-process collectives
    (ValueError naming the JAX option if unset)."""
    if jax.process_count() == 1:
        return
    per_process = collections.Counter(device.process_index for device in jax.devices())
    if len(set(per_process.values())) > 1:
        counts = ", ".join(f"process {i}: {n}" for i, n in sorted(per_process.items()))
        raise ProcessMismatch(f"the processes have unequal device counts ({counts}); start every process with as many "
                              "devices (the same JAX_NUM_CPU_DEVICES, or as many GPUs)")
    if jax.devices()[0].platform != "cpu":
        return
    chosen = jax.config.jax_cpu_collectives_implementation
    if chosen not in CPU_COLLECTIVES:
        raise ValueError(f"jax_cpu_collectives_implementation = {chosen!r} with {jax.process_count()} processes; "
                         f"expected one of {CPU_COLLECTIVES}: set jax.config.update("
                         "'jax_cpu_collectives_implementation', 'gloo') before jax.distributed.initialize()")


def put(x, sharding: jax.sharding.Sharding) -> jax.Array:
    """x (the same value on every process) laid out by sharding; PRNG key arrays through their raw data."""
    if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
        return jax.random.wrap_key_data(jax.device_put(jax.random.key_data(x), sharding),
                                        impl=jax.random.key_impl(x))
    return jax.device_put(x, sharding)


def host(x: jax.Array) -> np.ndarray:
    """The whole of a (possibly) process-spanning array as a numpy array, on every process."""
    if x.is_fully_addressable:
        return np.asarray(x)
    from jax.experimental import multihost_utils
    return np.asarray(multihost_utils.process_allgather(x, tiled=True))


def gather_json(value) -> list:
    """Every process's JSON value, in process order (each process passes its own)."""
    if jax.process_count() == 1:
        return [json.loads(json.dumps(value))]
    from jax.experimental import multihost_utils
    data = np.frombuffer(json.dumps(value, sort_keys=True).encode(), np.uint8)
    sizes = np.asarray(multihost_utils.process_allgather(np.array([data.size], np.int32))).ravel()
    padded = np.zeros(int(sizes.max()), np.uint8)
    padded[:data.size] = data
    rows = np.asarray(multihost_utils.process_allgather(padded))
    return [json.loads(bytes(row[:n]).decode()) for row, n in zip(rows, sizes)]


def agree(value: dict, what: str, differences: Callable[[dict, dict], list]) -> None:
    """ProcessMismatch on every process where some process's value differs from process 0's, naming both and
    the fields (differences(found, wanted) lists them)."""
    values = gather_json(value)
    for index, other in enumerate(values[1:], start=1):
        if other != values[0]:
            raise ProcessMismatch(f"process {index} was started with another {what} than process 0 (differs in "
                                  f"{differences(values[0], other)}); start every process with the same options")


def from_lead(fn: Callable[[], dict], errors: tuple[type[Exception], ...]) -> dict:
    """fn() computed by process 0 and its JSON result shared with all; an exception of the types errors raised
    there is raised on every process (as the first of errors, with process 0's message)."""
    if jax.process_count() == 1:
        return fn()
    outcome, failure = {}, None
    if lead():
        try:
            outcome = {"value": fn()}
        except errors as error:
            outcome, failure = {"error": str(error)}, error
    shared = gather_json(outcome)[0]
    if failure is not None:
        raise failure
    if "error" in shared:
        raise errors[0](f"process 0: {shared['error']}")
    return shared["value"]


def barrier(name: str) -> None:
    """Wait until every process has reached this point (no-op for one process)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        multihost_utils.sync_global_devices(name)


KEYS = "jaxleg/"  # this run's entries in the runtime's key-value store
STOP_KEY, HEARD_DIR, LEFT_DIR = KEYS + "stop", KEYS + "heard/", KEYS + "left/"
SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _client():
    from jax._src import distributed  # the runtime's key-value store: a channel beside the collectives
    return distributed.global_state.client


class Ending(NamedTuple):
    """What ``end_together`` started; ``leave`` ends the process once the run's work is over or refused."""

    done: threading.Event
    stopping: threading.Event  # set by a signal to this process: it ends the process itself, in a moment
    wakeup: tuple  # the signals' socket pair, open for as long as the run
    watcher: threading.Thread

    def leave(self, status: int) -> None:
        """Exit with status, process 0 last, once the others have gone: JAX's own exit stops process 0's
        coordination service while the others may still be shutting down, and at times that aborts them."""
        self.done.set()
        self.watcher.join(timeout=5.0)  # no poll of the key-value store after this
        me, count = jax.process_index(), jax.process_count()
        with contextlib.suppress(Exception):
            client = _client()
            if me > 0:
                client.key_value_set(f"{LEFT_DIR}{me}", str(status))
            else:
                deadline = time.monotonic() + 30.0
                while len(client.key_value_dir_get(LEFT_DIR)) < count - 1 and time.monotonic() < deadline:
                    time.sleep(0.05)
                time.sleep(0.2)  # their exits, under way
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)


def end_together(say: Callable[[str], None], *, every: float = 0.25) -> Ending:
    """End every process of the run within a few seconds when one of them gets SIGINT or SIGTERM: each prints one
    line through say and exits with 128 + the signal's number (the one signalled) or 1 (the others). Call it from
    the main thread once ``jax.distributed.initialize`` has returned (JAX's runtime takes SIGTERM for a
    preemption notice and lets the run go on: this takes it back).

    The folder stays resumable: every file of a run is written whole or not at all, and the lock dies with its
    process.
    """
    done, stopping = threading.Event(), threading.Event()
    me, count = jax.process_index(), jax.process_count()
    advice = "the folder is resumable: start the same commands again"

    def leave(line: str, status: int):
        say(f"{line}; {advice}")
        os._exit(status)

    wake, woken = socket.socketpair()  # whichever thread the signal interrupts, its number comes through here
    woken.setblocking(False)
    signal.set_wakeup_fd(woken.fileno(), warn_on_full_buffer=False)
    for number in SIGNALS:
        signal.signal(number, lambda *_: None)

    def on_signal():
        received = b""
        with contextlib.suppress(OSError):
            received = wake.recv(1)  # blocks: the pair stays open as long as the Ending is held
        if not received:  # closed as the interpreter exits
            return
        number = received[0]
        stopping.set()
        reason = f"process {me} received {signal.Signals(number).name}"
        with contextlib.suppress(Exception):
            client = _client()
            client.key_value_set(STOP_KEY, reason)
            if me == 0:  # the others read it from this process's service: wait until they have, or a while
                deadline = time.monotonic() + 10 * every + 2.0
                while len(client.key_value_dir_get(HEARD_DIR)) < count - 1 and time.monotonic() < deadline:
                    time.sleep(every / 5)
        leave(f"{reason}: every process of the run stops", 128 + number)

    def watch():
        while not done.is_set():
            try:
                client = _client()
                stopped = dict(client.key_value_dir_get(KEYS)).get(STOP_KEY)
                if stopped is not None and not stopped.startswith(f"process {me} "):  # on_signal says its own
                    client.key_value_set(f"{HEARD_DIR}{me}", "1")
                    leave(f"stopped: {stopped}", 1)
            except Exception:  # the coordinator is gone: the runtime ends this process, the log filter says why
                return
            time.sleep(every)

    threads = [threading.Thread(target=target, daemon=True, name=f"jaxleg-{target.__name__}")
               for target in (on_signal, watch)]
    for thread in threads:
        thread.start()
    return Ending(done, stopping, (wake, woken), threads[1])
