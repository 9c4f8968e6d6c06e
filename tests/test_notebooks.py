"""Every notebook runs top to bottom (public API only, CPU-sized)."""

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))
DEFAULT_LEVEL = {"06_any_robot.ipynb"}  # run at XLA's default LLVM level (below)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_executes(path, tmp_path, monkeypatch):
    # The notebooks are compile-bound: at LLVM's optimisation level 0 their kernels compile faster (notebook 04
    # alone: 287 -> 221 CPU s) and IEEE arithmetic is as it is (no fast-math at any level). Not for the suite:
    # its longer-running tests ran slower so. Added to the suite's flags (tests/conftest.py), which the kernel
    # inherits; beside jax 0.10's older emitters it changes little (notebook 04 alone: 115 -> 113 s).
    # Not for notebook 06 either: its Panda's programs compile barely faster at level 0 and run slower (alone, cold
    # cache, this CPU: 168 s at level 0, 149 s at the default; its second Monte Carlo of the same program 17 -> 3.6 s).
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_backend_optimization_level" not in flags and path.name not in DEFAULT_LEVEL:
        monkeypatch.setenv("XLA_FLAGS", f"{flags} --xla_backend_optimization_level=0".strip())
    nb = nbformat.read(path, as_version=4)
    source = "\n".join(cell.source for cell in nb.cells if cell.cell_type == "code")
    assert "jaxleg._" not in source, "notebooks use the public API only"
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
