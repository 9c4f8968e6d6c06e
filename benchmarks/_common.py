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


def median_time(fn, repeat=5, number=1) -> float:
    """Median wall time of fn() in s over `repeat` runs of `number` calls (fn must block)."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(number):
            fn()
        times.append((time.perf_counter() - start) / number)
    return statistics.median(times)
