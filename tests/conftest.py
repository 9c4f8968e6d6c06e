"""Tests run in float64 (JAX's x64 switched on here, never by the library)."""

import os

# The suite is compile-bound: LLVM's optimisation level 0 cuts the CPU time of the notebooks' compiles by a
# fifth (notebook 04: 287 -> 221 CPU s) and leaves IEEE arithmetic as it is (no fast-math at any level). The
# notebooks' kernels and the CLI's subprocesses inherit it; benchmarks and users compile at XLA's default.
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0")

import jax  # noqa: E402
import pytest

jax.config.update("jax_enable_x64", os.environ.get("JAXLEG_X64", "1") == "1")

# The notebooks take longest (minutes each, in a kernel of their own): each is a group of its own and they
# start first, slowest first, so that the two xdist workers run two at once and finish together.
_NOTEBOOK_ORDER = ("03_", "04_", "05_", "02_", "01_")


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
