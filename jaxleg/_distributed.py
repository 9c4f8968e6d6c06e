"""The Monte Carlo across processes, on JAX's multi-controller runtime (``jax.distributed``).

Every process runs the same program on a mesh of all processes' devices and
feeds the legs of its own devices; the results are gathered to every process
(``process_allgather``) and one process, process 0, writes the folder. With one
process each helper is the plain single-process operation.
"""

from __future__ import annotations

import json
from typing import Callable

import jax
import numpy as np

CPU_COLLECTIVES = ("gloo", "mpi")


class ProcessMismatch(ValueError):
    """The processes of one run were not started alike (the message names the process and the fields)."""


def lead() -> bool:
    """This process writes the output (process 0, or the only one)."""
    return jax.process_index() == 0


def check_runtime() -> None:
    """Several CPU processes need cross-process collectives: ValueError naming the JAX option if unset."""
    if jax.process_count() == 1 or jax.devices()[0].platform != "cpu":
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
    sizes = np.asarray(multihost_utils.process_allgather(np.array([data.size], np.int64))).ravel()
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
