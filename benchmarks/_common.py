"""Shared helpers for the benchmark scripts: environment banner and timing."""

import importlib.metadata as md
import platform
import statistics
import time

import jax


def _installed(name: str) -> bool:
    try:
        md.version(name)
        return True
    except md.PackageNotFoundError:
        return False


def banner(dtype) -> str:
    dev = jax.devices()[0]
    names = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "warp-lang")
    versions = ", ".join(f"{n} {md.version(n)}" for n in names if _installed(n))
    return (f"device: {dev.platform} {dev.device_kind} ({jax.device_count()} device(s)), "
            f"host: {platform.processor() or platform.machine()}, dtype: {dtype}, {versions}")


# An operation's weight in the op counts of throughput.py and kernel_cost.py: a transcendental as 20, a square
# root or division as 10, any other arithmetic as 1.
OP_WEIGHTS = {"sin": 20, "cos": 20, "exp": 20, "tanh": 20, "log": 20, "sqrt": 10, "rsqrt": 10, "div": 10}


def inner_jaxprs(eqn) -> list:
    """The jaxprs inside an equation (a scan's body, a cond's branches, a Pallas kernel's body)."""
    out = []
    for value in eqn.params.values():
        for v in value if isinstance(value, (tuple, list)) else [value]:
            if hasattr(v, "consts") and hasattr(v, "jaxpr"):  # a ClosedJaxpr
                out.append(v.jaxpr)
            elif hasattr(v, "eqns"):
                out.append(v)
    return out


def median_time(fn, repeat=5, number=1) -> float:
    """Median wall time of fn() in s over `repeat` runs of `number` calls (fn must block)."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(number):
            fn()
        times.append((time.perf_counter() - start) / number)
    return statistics.median(times)
