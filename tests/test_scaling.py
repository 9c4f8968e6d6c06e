"""benchmarks/scaling.py: the Monte Carlo on 1 and 2 CPU devices, and its comparison of the per-leg statistics."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "scaling.py"


def _load():
    spec = importlib.util.spec_from_file_location("scaling", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=600)


@pytest.mark.slow  # 50 s; test_monte_carlo's 1-against-4-devices test checks the same identity
def test_one_and_two_cpu_devices_give_identical_statistics(tmp_path):
    done = _run("--devices", "1", "2", "--out", str(tmp_path), "--legs", "8", "--duration", "0.2", "--chunk", "8",
                 "--hold", "0.1", "--scenario", "ideal")
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads((tmp_path / "scaling.json").read_text())
    assert [r["devices"] for r in result["rows"]] == [1, 2]
    assert [len(r["device_names"]) for r in result["rows"]] == [1, 2]
    assert [r["statistics"] for r in result["rows"]] == ["baseline", "identical"]
    assert result["block"] == 4 and result["rows"][0]["scaling"] == 1.0
    assert all(r["plant_steps_per_s"] > 0 and r["converged_fraction"] == 1.0 for r in result["rows"])
    # a second call would resume the same folders and time nothing: refused, naming --out
    again = _run("--devices", "1", "--out", str(tmp_path), "--legs", "8", "--duration", "0.2", "--chunk", "8",
                 "--hold", "0.1", "--scenario", "ideal")
    assert again.returncode == 2 and "--out" in again.stderr and "devices_1 exists" in again.stderr


def test_difference_tells_equal_from_unequal_statistics():
    scaling = _load()
    a = {"final_rel_error": np.array([1e-3, np.nan]), "diverged": np.array([False, True])}
    assert scaling._difference(a, {k: v.copy() for k, v in a.items()}) == "identical"
    b = {**a, "final_rel_error": np.array([1e-3 + 1e-15, np.nan])}
    assert scaling._difference(a, b).startswith("differs: 1 fields, largest final_rel_error")


def test_bad_options_are_refused_naming_them(tmp_path):
    for option in ("--devices", "--processes"):
        for counts in (["0"], ["2", "2"]):
            done = _run(option, *counts, "--out", str(tmp_path))
            assert done.returncode == 2 and option in done.stderr and "distinct positive" in done.stderr
    done = _run("--devices", "1", "3", "--out", str(tmp_path), "--legs", "8", "--chunk", "8")
    assert done.returncode == 2 and "--chunk" in done.stderr and "multiple of 3" in done.stderr
    done = _run("--out", str(tmp_path), "--legs", "-4")
    assert done.returncode == 2 and "--legs" in done.stderr


@pytest.mark.slow  # 60 s; tests/test_distributed.py checks the same identity through the command
def test_one_and_two_processes_give_identical_statistics(tmp_path):
    done = _run("--processes", "1", "2", "--devices", "1", "--out", str(tmp_path), "--legs", "8", "--duration",
                "0.2", "--chunk", "8", "--hold", "0.1", "--scenario", "ideal")
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads((tmp_path / "scaling.json").read_text())
    assert [(r["processes"], r["devices"], len(r["device_names"])) for r in result["rows"]] == [(1, 1, 1), (2, 1, 2)]
    assert [r["statistics"] for r in result["rows"]] == ["baseline", "identical"]
    assert (tmp_path / "processes_2_devices_1" / "legs.npz").exists()
