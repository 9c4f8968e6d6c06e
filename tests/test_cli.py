"""The simulate command: files, keys, and one-line errors naming the option."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxleg import cli, _defaults
from helpers import documentation, user_env
from test_robot import BRANCHED, ROBOTS, URDFS


@pytest.mark.parametrize("command, argv, option", [
    ("montecarlo", ["--legs", "0"], "--legs"), ("montecarlo", ["--spread", "1.5"], "--spread"),
    ("montecarlo", ["--tol", "0"], "--tol"), ("montecarlo", ["--chunk", "-3"], "--chunk"),
    ("montecarlo", ["--plant", "ode"], "--plant"), ("montecarlo", ["--estimator", "ekf"], "--estimator"),
    ("montecarlo", ["--time-chunk", "0.25"], "--time-chunk"), ("montecarlo", ["--block", "7"], "--block"),
    ("montecarlo", ["--mass-spread", "-0.1"], "--mass-spread"), ("montecarlo", ["--friction", "-1"], "--friction"),
    ("montecarlo", ["--kernel", "pallas", "--plant", "mjx"], "--kernel"),
    ("montecarlo", ["--kernel", "cuda"], "--kernel"),
    ("montecarlo", ["--kernel", "pallas", "--legs", "6", "--chunk", "6", "--duration", "0.1", "--hold", "0",
                    "--scenario", "ideal"], "--block"),
    ("montecarlo", ["--duration", "0.5"], "--hold"),  # the default 1 s hold is longer than the run
    ("montecarlo", ["--duration", "1.004"], "--duration"), ("montecarlo", ["--time-chunk", "0.015"], "--time-chunk"),
    ("montecarlo", ["--duration", "1e308"], "--duration"), ("montecarlo", ["--duration", "1e22"], "--duration"),
    ("montecarlo", ["--time-chunk", "1e308"], "--time-chunk"), ("montecarlo", ["--legs", "1e3"], "--legs"),
    ("montecarlo", ["--dur", "1"], "--dur"), ("montecarlo", ["--scenario", "lab"], "--scenario"),
    ("montecarlo", ["--preset", "thesis"], "--preset"), ("montecarlo", ["--hold", "-1"], "--hold"),
    ("montecarlo", ["--estimator", "slotine-li", "--controller", "slotine-li", "--friction-columns"],
     "--friction-columns"),
    ("montecarlo", ["--out", "/proc/jaxleg"], "--out"), ("simulate", ["--out", "/sys/jaxleg"], "--out"),
    ("simulate", ["--out", "/proc"], "--out"),
    ("montecarlo", ["--num-processes", "2", "--process-id", "0"], "--coordinator"),
    ("montecarlo", ["--coordinator", "localhost:1234", "--num-processes", "2", "--process-id", "2"], "--process-id"),
    ("montecarlo", ["--coordinator", "localhost", "--num-processes", "2", "--process-id", "0"], "--coordinator"),
    ("montecarlo", ["--coordinator", "localhost:1234", "--num-processes", "0", "--process-id", "0"],
     "--num-processes"),
] + [("simulate", argv, option) for argv, option in [
    (["--duration", "-1"], "--duration"),
    (["--duration", "abc"], "--duration"),
    (["--trajectory", "circle"], "--trajectory"),
    (["--controller", "lqr"], "--controller"),
    (["--params", "cm"], "--params"),
    (["--estimator", "kalman"], "--estimator"),
    (["--forgetting", "1.5"], "--forgetting"),
    (["--accel", "measured"], "--accel"),
    (["--com-error", "-2"], "--com-error"),
    (["--payload", "-1"], "--payload"),
    (["--plant", "bullet"], "--plant"),
    (["--dtype", "float16"], "--dtype"),
    (["--seed", "x"], "--seed"),
    (["--seed", "-1"], "--seed"),
    (["--damping", "-0.5"], "--damping"),
    (["--armature", "nan"], "--armature"),
    (["--q-noise", "-1"], "--q-noise"),
    (["--controller", "slotine-li"], "--estimator"),
    (["--estimator", "rls-physical"], "--estimator"),  # needs --params inertial
    (["--p0", "0"], "--p0"),
    (["--max-trace", "-1"], "--max-trace"),
    (["--robot", "/nonexistent/arm.urdf"], "--robot"),
    (["--robot", str(ROBOTS / URDFS["ur5"]), "--trajectory", "quintic"], "--trajectory"),
    (["--robot", str(ROBOTS / URDFS["ur5"]), "--params", "com"], "--params"),
]] + [("tune", ["--estimator", "composite"], "--estimator"), ("tune", ["--p0", "-1"], "--p0")])
def test_bad_options_exit_nonzero_with_one_line_naming_the_option(command, argv, option, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main([command, *argv])
    assert exit_info.value.code != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and option in err, err


def test_simulate_writes_log_and_summary(tmp_path):
    out = tmp_path / "run"
    # a subprocess, as a user runs it (and so the CLI's x64 switch stays out of this test process)
    done = subprocess.run([sys.executable, "-m", "jaxleg", "simulate", "--duration", "1.0", "--params", "inertial",
                           "--estimator", "rls-physical", "--dtype", "float32", "--out", str(out)], capture_output=True, text=True, timeout=600,
                          env=user_env())
    assert done.returncode == 0, done.stderr
    assert "tracking RMS" in done.stdout
    summary = json.loads((out / "summary.json").read_text())
    for key in ("config", "final_rel_error", "tracking_rms", "compile_s", "run_s", "plant_steps_per_s",
                "versions", "device", "dtype"):
        assert key in summary
    assert summary["dtype"] == "float32" and summary["config"]["params"] == "inertial"
    assert set(summary["versions"]) >= {"jax", "mujoco", "jaxleg"}
    log = np.load(out / "log.npz")
    assert log["t"].shape == (100,) and log["q"].shape == (100, 4) and log["theta_hat"].shape == (100, 20)
    assert log["q"].dtype == np.float32
    assert log["physical"].all() and not log["diverged"].any()  # the consistent estimator, in float32
    np.testing.assert_allclose(log["t"][1] - log["t"][0], 0.01, rtol=1e-5)
    assert (out / "simulate.png").stat().st_size > 10_000


def test_simulate_runs_a_robot_from_its_file(tmp_path):
    """simulate --robot: an MJCF of five joints (a slide and a branch among them), its base parameters by default,
    its joints' names in the summary and the figure; no CoM distances (a robot's bodies have no link axis)."""
    (tmp_path / "branched.xml").write_text(BRANCHED)
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "jaxleg", "simulate", "--robot", str(tmp_path / "branched.xml"),
                           "--duration", "2.0", "--out", str(out)], capture_output=True, text=True, timeout=600,
                          env=user_env())
    assert done.returncode == 0, done.stderr
    assert "branched (5 joints, 3 bodies)" in done.stdout and "CoM distance" not in done.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["robot"] == "branched" and summary["joint_names"] == ["a1", "a2", "a3", "b", "c"]
    assert summary["config"]["params"] == "base" and summary["com_distance_error_mm"] is None
    assert summary["final_rel_error_identifiable"] < 1e-3 and not summary["diverged"]
    log = np.load(out / "log.npz")
    assert log["q"].shape == (200, 5) and log["theta_hat"].shape[1] < 30  # the base parameters, fewer than 30
    assert (out / "simulate.png").stat().st_size > 10_000


@pytest.mark.slow  # 70 s, its compile; the library's run (test_robot_loop.py) and simulate --robot check the parts
def test_montecarlo_runs_perturbed_robots_from_a_file(tmp_path):
    """montecarlo --robot: four perturbed copies of an MJCF tree, the vmapped loop (the kernels are the leg's), the
    robot pinned in config.json, no per-link lines."""
    (tmp_path / "branched.xml").write_text(BRANCHED)
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "jaxleg", "montecarlo", "--robot", str(tmp_path / "branched.xml"),
                           "--legs", "4", "--duration", "1.0", "--hold", "0.5", "--scenario", "ideal", "--out",
                           str(out)], capture_output=True, text=True, timeout=600,
                          env=user_env())
    assert done.returncode == 0, done.stderr
    assert "4 branched robots (5 joints)" in done.stdout and "the Pallas kernels run on GPUs, this is cpu" in done.stdout
    assert "first-moment error" not in done.stdout and "CoM distance error" not in done.stdout
    assert json.loads((out / "config.json").read_text())["robot"]["name"] == "branched"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["legs"] == 4 and summary["diverged"] == 0
    legs = np.load(out / "legs.npz")
    assert legs["theta_hat"].shape[0] == 4 and legs["theta_hat"].shape[1] < 30  # base parameters


def test_monte_carlo_default_chunk_fills_every_cpu_device_and_a_gpu_without_much_padding():
    from jaxleg._defaults import CPU_BLOCK, GPU_CHUNK, PALLAS_BLOCK
    auto_chunk = _defaults.auto_chunk
    assert auto_chunk(65536, "cpu", 2) == 2 * CPU_BLOCK
    readme = documentation()
    assert f"in chunks of up to {CPU_BLOCK} legs per device" in readme
    assert f"picks up to {CPU_BLOCK} per CPU device on a CPU" in readme
    assert auto_chunk(100, "cpu", 2) == 100 and auto_chunk(3, "cpu", 4) == 3
    for legs in (1, 256, 1000, 16384, 65536):
        chunk = auto_chunk(legs, "gpu", 1)
        assert chunk % PALLAS_BLOCK == 0 and chunk <= GPU_CHUNK  # a whole number of Pallas blocks
        assert chunk >= min(legs, GPU_CHUNK) and chunk - legs < PALLAS_BLOCK  # one chunk pads less than a block


def test_out_naming_a_file_and_impossible_legs_are_refused_before_any_work(tmp_path, capsys):
    a_file = tmp_path / "file"
    a_file.write_text("")
    for argv, option in ((["simulate", "--out", str(a_file)], "--out"),
                         (["montecarlo", "--out", str(a_file)], "--out"),
                         (["montecarlo", "--legs", "1000000000", "--out", str(tmp_path / "mc")], "--legs")):
        with pytest.raises(SystemExit) as exit_info:
            cli.main(argv)
        assert exit_info.value.code == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and option in err, err
    assert "GiB" in err and not list((tmp_path / "mc").glob("*.npz"))


def test_the_cpu_is_split_into_one_device_per_core_unless_the_user_chose(monkeypatch):
    monkeypatch.delenv("JAX_NUM_CPU_DEVICES", raising=False)
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")  # another flag: still split
    assert cli._runtime.cpu_split() == (len(os.sched_getaffinity(0)), "one per core (set JAX_NUM_CPU_DEVICES to choose)")
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=3")
    assert cli._runtime.cpu_split()[0] is None
    monkeypatch.setenv("JAX_NUM_CPU_DEVICES", "1")
    assert cli._runtime.cpu_split() == (None, "JAX_NUM_CPU_DEVICES=1")


def test_montecarlo_on_its_defaults_uses_every_core_and_records_the_layout(tmp_path):
    out = tmp_path / "mc"
    done = subprocess.run([sys.executable, "-m", "jaxleg", "montecarlo", "--legs", "6", "--duration", "1",
                           "--hold", "0.5", "--out", str(out)], capture_output=True, text=True, timeout=600,
                          env=user_env())
    assert done.returncode == 0, done.stderr[-2000:]
    cores = len(os.sched_getaffinity(0))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["devices"] == ["cpu:cpu"] * cores  # jax.devices() of the run: one per core
    layout = summary["layout"]
    assert layout == {"devices": cores, "platform": "cpu", "devices_from": "one per core (set JAX_NUM_CPU_DEVICES "
                      "to choose)", "chunk": 6, "block": -(-6 // cores), "processes": 1}
    assert f"{cores} cpu device(s) (one per core" in done.stdout and "chunks of 6 legs" in done.stdout
    # --kernel auto: the vmapped loop here, the reason printed, the kernel run pinned in the folder
    assert "jaxleg montecarlo: kernel xla (the vmapped loop): the Pallas kernels run on GPUs, this is cpu" in done.stdout
    assert json.loads((out / "config.json").read_text())["execution"]["kernel"] == "xla"
    # what the data can see: the spectrum, the per-leg estimate and truth, the two converged fractions, printed
    well = np.load(out / "identifiability.npz")
    assert well["singular_values"].shape == (5,) and well["directions"].shape == (5, 5) and float(well["cutoff"]) == 0.01
    assert list(well["well_determined"]) == [0, 1, 2, 3]
    legs = np.load(out / "legs.npz")
    assert legs["theta_hat"].shape == legs["theta_true"].shape == (6, 5) and legs["mass_true"].shape == (6, 2)
    assert legs["well_determined_error"].shape == (6,) and legs["first_moment_error"].shape == (6, 2)
    assert summary["identifiability"]["well_determined"] == 4 and len(summary["identifiability"]["weak_directions"]) == 1
    assert "converged_fraction_all_directions" in summary and "first_moment_error_kg_m" in summary
    for line in ("well-determined directions         4 of 5", "  weak ", "on all identifiable directions",
                 "first-moment error kg m, upper", "mass floor (m c / m_nom) mm, lower"):
        assert line in done.stdout, line


def test_version_help_and_option_groups(capsys):
    import importlib.metadata as md

    import jaxleg
    assert (Path(jaxleg.__file__).parent / "py.typed").exists()  # PEP 561: the annotations are for type checkers
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.startswith(f"jaxleg {jaxleg.__version__} (jax {md.version('jax')}, jaxlib ")
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    listing = capsys.readouterr().out.split("for each one's options):\n", 1)[1].split("\n\n")[0].splitlines()
    assert [line.split()[0] for line in listing] == ["simulate", "montecarlo", "tune"]  # one line each
    parser = cli.parser()
    for command, sub in parser._subparsers._group_actions[0].choices.items():
        titles = [g.title for g in sub._action_groups if g._group_actions]
        assert titles[1:] == ["experiment", "controller and estimator", "scenario (sensors, population, plant)",
                              "plant-only effects and sensors (all joints; default: the scenario's)",
                              "output and precision"] + {"simulate": ["performance"], "tune": [], "montecarlo": [
                                  "performance", "several processes (jax.distributed; on Slurm or Open MPI detected "
                                  "without these)"]}[command], command
        assert [a.dest for a in sub._action_groups[1]._group_actions] == ["help"]  # no option left ungrouped


def test_layout_says_when_the_cpu_could_not_be_split(monkeypatch):
    import jax

    import jaxleg
    config = jaxleg.montecarlo.MonteCarloConfig.make(jaxleg.LoopConfig(), legs=8, spread=0.2, tol=0.05, chunk=8)
    n = jax.device_count()
    monkeypatch.setattr(cli._runtime, "cpu_split", lambda: (n, "one per core (set JAX_NUM_CPU_DEVICES to choose)"))
    assert cli._runtime.device_layout(jax, config)["devices_from"].startswith("one per core")
    # main() called where JAX had already started with other devices: the split did not happen, and it says so
    monkeypatch.setattr(cli._runtime, "cpu_split", lambda: (n + 1, "one per core (set JAX_NUM_CPU_DEVICES to choose)"))
    layout = cli._runtime.device_layout(jax, config)
    assert layout["devices_from"] == "JAX's own: it had started before the command"
    assert layout["devices"] == n and layout["block"] == -(-8 // n)


LIMITED = """
import resource, sys
resource.setrlimit(resource.RLIMIT_FSIZE, (3000, 3000))
from jaxleg import cli
sys.exit(cli.main(sys.argv[1:]))
"""


@pytest.mark.parametrize("fault", ["file-size limit", "summary.json a folder"])
def test_a_failed_write_is_one_line_and_the_files_left_are_whole(fault, tmp_path):
    args = ["montecarlo", "--legs", "4", "--chunk", "4", "--duration", "0.2", "--hold", "0.1", "--out", str(tmp_path)]
    if fault == "summary.json a folder":
        (tmp_path / "summary.json").mkdir()
    head = [sys.executable, "-c", LIMITED] if fault == "file-size limit" else [sys.executable, "-m", "jaxleg"]
    # A cache of its own: under the size limit every compilation-cache entry it wrote would be cut short, and
    # the suite's shared cache would hand that to every later reader (a warning, or a write failing on the
    # eviction's missing access-time file).
    env = {**os.environ, "JAXLEG_CACHE_DIR": str(tmp_path.parent / "own-cache"),
           "JAX_COMPILATION_CACHE_DIR": str(tmp_path.parent / "own-cache")}
    done = subprocess.run(head + args, capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 2, done.stdout + done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("jaxleg montecarlo: error:")]
    assert len(errors) == 1 and errors[0].startswith("jaxleg montecarlo: error: argument --out: cannot write "), \
        done.stderr
    assert "Traceback" not in done.stderr
    for npz in tmp_path.glob("*.npz"):
        with np.load(npz) as data:
            assert all(data[k].size >= 0 for k in data.files)
    assert not list(tmp_path.glob(".*.tmp"))


def test_the_compilation_cache_is_locked_and_takes_a_folder_written_unlocked(tmp_path):
    """use_compilation_cache: JAX's cache with a size (its reads and writes under a file lock); an entry
    without the access-time file JAX's eviction reads (written unlocked, or cut short) removed, a whole one
    kept as it was."""
    from types import SimpleNamespace

    from jaxleg.cli._runtime import CACHE_MAX_BYTES, use_compilation_cache
    (tmp_path / "jit_f-0a1b-cache").write_bytes(b"old")
    (tmp_path / "jit_g-2c3d-cache").write_bytes(b"new")
    (tmp_path / "jit_g-2c3d-atime").write_bytes(b"\x01" * 8)
    seen = {}
    use_compilation_cache(SimpleNamespace(config=SimpleNamespace(update=seen.__setitem__)), tmp_path, 2.0)
    assert seen == {"jax_compilation_cache_dir": str(tmp_path), "jax_persistent_cache_min_compile_time_secs": 2.0,
                    "jax_compilation_cache_max_size": CACHE_MAX_BYTES} and CACHE_MAX_BYTES > 0
    assert not (tmp_path / "jit_f-0a1b-cache").exists() and not (tmp_path / "jit_f-0a1b-atime").exists()
    assert (tmp_path / "jit_g-2c3d-cache").read_bytes() == b"new"  # left as it was
    assert (tmp_path / "jit_g-2c3d-atime").read_bytes() == b"\x01" * 8
