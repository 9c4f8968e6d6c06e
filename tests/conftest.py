"""Tests run in float64 (JAX's x64 switched on here, never by the library)."""

import gc
import os
from importlib.metadata import version
from pathlib import Path

# XLA's older CPU fusion emitters, which jaxleg's own programs ask for (``jaxleg.compiler_options``: they
# compile its hundreds of small fusions faster), for every program the tests compile, plain ``jax.jit`` too:
# the suite is compile-bound. XLA_FLAGS is read when the backend starts, so before jax is imported; the
# notebooks' kernels and the CLI's subprocesses inherit it. jax 0.11's XLA dropped the option (and rejects it).
if tuple(int(x) for x in version("jaxlib").split(".")[:2]) < (0, 11):
    os.environ["XLA_FLAGS"] = " ".join(filter(None, (os.environ.get("XLA_FLAGS"),
                                                     "--xla_cpu_use_fusion_emitters=false")))

import hypothesis  # noqa: E402
import jax  # noqa: E402
import pytest

jax.config.update("jax_enable_x64", os.environ.get("JAXLEG_X64", "1") == "1")

from jaxleg.cli._runtime import CACHE_MAX_BYTES, use_compilation_cache  # noqa: E402 (after x64: jaxleg with it)

# One persistent compilation cache for the test workers, the notebooks' kernels and the command-line
# subprocesses: the CLI's own (JAXLEG_CACHE_DIR, default ~/.cache/jaxleg/jax), so a program compiled by
# one of them, or by an earlier run, is read back by the others. JAX keys each entry by the program,
# its options, the devices and the JAX version: a hit is the same executable.
CACHE = Path(os.environ.setdefault("JAXLEG_CACHE_DIR", str(Path.home() / ".cache" / "jaxleg" / "jax")))
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(CACHE))  # what a notebook's kernel starts with
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(CACHE_MAX_BYTES))  # locked reads and writes
use_compilation_cache(jax, Path(os.environ["JAX_COMPILATION_CACHE_DIR"]),
                      float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))

# The same examples on every run (CI's result is the clone's, not the draw's); HYPOTHESIS_PROFILE=explore
# draws new ones and keeps the failures found in .hypothesis/.
hypothesis.settings.register_profile("reproducible", derandomize=True, database=None)
hypothesis.settings.register_profile("explore", derandomize=False)
hypothesis.settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "reproducible"))

# The notebooks take longest (minutes each, in a kernel of their own): each is a group of its own and they
# start first, slowest first, so that the two xdist workers run two at once and finish together.
_NOTEBOOK_ORDER = ("05_", "03_", "04_", "06_", "02_", "01_")


def _notebook_rank(item) -> int:
    if "test_notebooks" not in item.nodeid:
        return len(_NOTEBOOK_ORDER) + 1
    return next((i for i, prefix in enumerate(_NOTEBOOK_ORDER) if f"[{prefix}" in item.nodeid),
                len(_NOTEBOOK_ORDER))


@pytest.hookimpl(tryfirst=True)  # before xdist reads the groups (--dist loadgroup)
def pytest_collection_modifyitems(items):
    for item in items:  # every other file is one group: its tests share compiled programs
        file = item.nodeid.split("::")[0]
        item.add_marker(pytest.mark.xdist_group(item.nodeid if "test_notebooks" in file else file))
    items.sort(key=_notebook_rank)


MAPS = Path("/proc/self/maps")  # Linux: one line per memory region of this process
MAX_MAPS = 40_000  # some 20 robot loops' executables; the kernel refuses past vm.max_map_count (65 530)


@pytest.fixture(autouse=True)
def _bounded_memory_maps():
    """The worker's compiled programs freed once they hold more than MAX_MAPS memory regions. XLA's CPU JIT maps
    regions for every executable (about 2 000 for a robot's closed loop, 6 for a small eager op), and a worker
    that kept them all passed the kernel's vm.max_map_count: mmap failed and LLVM aborted the worker ("Unable to
    allocate section memory"; "Fatal Python error: Aborted" in whichever test compiled next, in CI and here). The
    persistent cache serves again what took long to compile."""
    yield
    if MAPS.exists() and sum(1 for _ in MAPS.open()) > MAX_MAPS:
        jax.clear_caches()
        gc.collect()
