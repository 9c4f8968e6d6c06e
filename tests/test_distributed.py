"""The Monte Carlo as two cooperating processes (jax.distributed, gloo on this CPU) against one process.

Every run is ``python -m jaxleg montecarlo`` in subprocesses on localhost, one CPU device each, the same
--block: the per-leg results must be those of the single process bit for bit.
"""

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import user_env

pytestmark = pytest.mark.xdist_group("distributed")  # one worker: the runs share the cache and the reference

RUN = ["montecarlo", "--legs", "32", "--chunk", "16", "--block", "8", "--duration", "0.2", "--time-chunk", "0.1",
       "--hold", "0.1", "--dtype", "float64", "--connect-timeout", "30"]
# --connect-timeout is also how long a silent peer is tolerated (JAX's heartbeat timeout): at 10 s, two processes
# compiling beside the suite's other worker on a 2-core machine once missed their heartbeats and aborted
# process 1 kills itself right after the first piece of the run has been gathered (and process 0 writes it)
KILLED = """
import os, sys
import jax
from jaxleg import cli, montecarlo
run = montecarlo.run_monte_carlo
def after_write(i, j):
    if jax.process_index() == 1:
        os._exit(9)
montecarlo.run_monte_carlo = lambda *args, **kwargs: run(*args, after_write=after_write, **kwargs)
sys.exit(cli.main(sys.argv[1:]))
"""


def _port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _env(cache: Path) -> dict:
    return user_env(JAXLEG_CACHE_DIR=str(cache), JAX_NUM_CPU_DEVICES="1", PYTHONUNBUFFERED="1")


def _start(cache: Path, args: list, script: str | None = None) -> subprocess.Popen:
    head = [sys.executable, "-c", script] if script else [sys.executable, "-m", "jaxleg"]
    return subprocess.Popen(head + args, env=_env(cache), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _processes(cache: Path, out: Path, args: list = (), *, second: list | None = None, script: str | None = None,
               timeout: float = 300) -> list[tuple[int, str, float]]:
    """Two processes of one run; (exit status, output, seconds) of each."""
    coordinator = ["--coordinator", f"localhost:{_port()}", "--num-processes", "2"]
    start = time.perf_counter()
    procs = [_start(cache, [*RUN, *args, *coordinator, "--process-id", "0", "--out", str(out)]),
             _start(cache, [*RUN, *(args if second is None else second), *coordinator, "--process-id", "1",
                            "--out", str(out)], script)]
    done = []
    for p in procs:
        output, _ = p.communicate(timeout=timeout)
        done.append((p.returncode, output, time.perf_counter() - start))
    return done


def _legs(out: Path) -> dict:
    with np.load(out / "legs.npz") as data:
        return {k: data[k] for k in data.files}


@pytest.fixture(scope="module")
def cache():
    return Path(os.environ["JAXLEG_CACHE_DIR"])  # the suite's (tests/conftest.py)


@pytest.fixture(scope="module")
def single(cache, tmp_path_factory):
    """The per-leg table of the run in one process."""
    out = tmp_path_factory.mktemp("single")
    done = subprocess.run([sys.executable, "-m", "jaxleg", *RUN, "--out", str(out)], env=_env(cache),
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    return _legs(out)


def _assert_same(found: dict, expected: dict):
    assert found.keys() == expected.keys()
    for name in expected:
        np.testing.assert_array_equal(found[name], expected[name], err_msg=name)


def test_two_processes_equal_one_bit_for_bit(cache, single, tmp_path):
    done = _processes(cache, tmp_path)
    for status, output, _ in done:
        assert status == 0, output
    assert "2 cpu device(s) in 2 processes" in done[0][1]
    assert "process 1 of 2 done" in done[1][1]
    _assert_same(_legs(tmp_path), single)
    assert sorted(p.name for p in tmp_path.glob("*.npz")) == ["chunk_00000.npz", "chunk_00001.npz",
                                                             "identifiability.npz", "legs.npz"]


def _clean(output: str) -> None:
    """What a failed process of a run prints: its own lines, no Python traceback, no stack of the C++ runtime."""
    for noise in ("Traceback", "Check failure", "terminate called", "coordination_service"):
        assert noise not in output, output


def test_a_killed_process_stops_the_run_and_one_process_resumes_it_to_the_same_results(cache, single, tmp_path):
    (status0, output0, seconds0), (status1, _, _) = _processes(cache, tmp_path, script=KILLED)
    assert status1 == 9
    assert status0 != 0, output0  # process 0 stops itself (the coordinator misses process 1), it does not hang
    assert seconds0 < 60
    _clean(output0)
    assert "the folder is resumable" in output0, output0
    written = sorted(p.name for p in tmp_path.glob("*.npz"))
    assert written and "legs.npz" not in written  # the piece or chunk the run had finished, kept
    # one process on one device: rounds of 8 legs where the two processes ran 16 (the pieces hold each leg's state)
    done = subprocess.run([sys.executable, "-m", "jaxleg", *RUN, "--out", str(tmp_path)], env=_env(cache),
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    _assert_same(_legs(tmp_path), single)


# the process sends itself the signal right after the first piece of the run is written
SIGNALLED = """
import os, signal, sys
import jax
from jaxleg import cli, montecarlo
run = montecarlo.run_monte_carlo
def after_write(i, j):
    if jax.process_index() == {who}:
        os.kill(os.getpid(), signal.{signal})
montecarlo.run_monte_carlo = lambda *args, **kwargs: run(*args, after_write=after_write, **kwargs)
sys.exit(cli.main(sys.argv[1:]))
"""


@pytest.mark.parametrize("signal, who", [pytest.param("SIGINT", 1, marks=pytest.mark.slow),  # 60 s each
                                         ("SIGTERM", 0)])
def test_a_signal_to_one_process_stops_every_process_and_the_folder_resumes(cache, tmp_path, signal, who):
    import signal as signals
    script = SIGNALLED.format(who=who, signal=signal)
    coordinator = ["--coordinator", f"localhost:{_port()}", "--num-processes", "2"]
    run = [*RUN, "--duration", "0.5"]  # 10 pieces: the signal comes after the first, long before the last
    start = time.perf_counter()
    procs = [_start(cache, [*run, *coordinator, "--process-id", str(i), "--out", str(tmp_path)], script)
             for i in (0, 1)]
    done = [(p.wait(timeout=120), p.communicate()[0], time.perf_counter() - start) for p in procs]
    (status, output, _), (other_status, other_output, _) = done[who], done[1 - who]
    assert status == 128 + getattr(signals, signal), output
    assert f"process {who} received {signal}: every process of the run stops" in output, output
    assert other_status == 1 and f"stopped: process {who} received {signal}" in other_output, other_output
    assert max(seconds for _, _, seconds in done) - min(seconds for _, _, seconds in done) < 10
    for _, text, _ in done:
        _clean(text)
    assert "legs.npz" not in [p.name for p in tmp_path.glob("*.npz")]
    for status, output, _ in _processes(cache, tmp_path, ["--duration", "0.5"]):
        assert status == 0, output
    assert _legs(tmp_path)["final_rel_error"].shape == (32,)


def test_processes_started_unlike_are_refused_naming_the_difference(cache, tmp_path):
    done = _processes(cache, tmp_path, second=["--legs", "16"], timeout=120)
    for status, output, seconds in done:
        assert status == 2, output
        assert "argument --process-id: process 1 was started with another configuration" in output, output
        assert "population.legs" in output
        assert seconds < 120
    assert not list(tmp_path.glob("*.npz"))


@pytest.mark.parametrize("second, env, expected", [
    (["--dtype", "float32"], {}, "differs in ['dtype'"),
    ([], {"JAX_NUM_CPU_DEVICES": "2"}, "unequal device counts (process 0: 1, process 1: 2)"),
    (["--out", "OTHER"], {}, "differs in ['out']")])
def test_processes_of_other_dtypes_devices_or_folders_are_refused_at_once(cache, tmp_path, second, env, expected):
    coordinator = ["--coordinator", f"localhost:{_port()}", "--num-processes", "2"]
    second = [str(tmp_path / "other") if arg == "OTHER" else arg for arg in second]
    procs = [_start(cache, [*RUN, *coordinator, "--process-id", "0", "--out", str(tmp_path)]),
             subprocess.Popen([sys.executable, "-m", "jaxleg", *RUN, *coordinator, "--process-id", "1",
                               "--out", str(tmp_path), *second], env={**_env(cache), **env}, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)]
    for p in procs:
        output = p.communicate(timeout=120)[0]
        assert p.returncode == 2, output
        assert "argument --process-id:" in output and expected in output, output
        _clean(output)
    assert not list(tmp_path.glob("*.npz"))


def test_a_held_port_and_a_duplicate_process_id_are_refused_at_once(cache, tmp_path):
    with socket.socket() as held:
        held.bind(("localhost", 0))
        held.listen()
        port = held.getsockname()[1]
        done = subprocess.run([sys.executable, "-m", "jaxleg", *RUN, "--coordinator", f"localhost:{port}",
                               "--num-processes", "2", "--process-id", "0", "--out", str(tmp_path)],
                              env=_env(cache), capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stdout + done.stderr
    assert f"argument --coordinator: localhost:{port}: port {port} is in use" in done.stderr
    coordinator = ["--coordinator", f"localhost:{_port()}", "--num-processes", "2"]
    waiting = _start(cache, [*RUN, *coordinator, "--process-id", "1", "--out", str(tmp_path)])
    try:
        deadline = time.perf_counter() + 60
        while not (tmp_path / ".process-1.lock").exists() or not (tmp_path / ".process-1.lock").read_text():
            assert time.perf_counter() < deadline
            time.sleep(0.2)
        start = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "jaxleg", *RUN, *coordinator, "--process-id", "1",
                               "--out", str(tmp_path)], env=_env(cache), capture_output=True, text=True, timeout=60)
        assert done.returncode == 2, done.stdout + done.stderr
        assert (f"argument --process-id: 1: a process given that id already runs on {tmp_path} "
                f"(pid {waiting.pid})") in done.stderr
        assert time.perf_counter() - start < 30
    finally:
        waiting.kill()
        waiting.communicate()


def test_a_missing_process_times_out_naming_the_coordinator(cache, tmp_path):
    args = [*RUN, "--coordinator", f"localhost:{_port()}", "--num-processes", "2", "--process-id", "0",
            "--connect-timeout", "3", "--out", str(tmp_path)]
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "jaxleg", *args], env=_env(cache), capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 2, done.stdout + done.stderr
    assert "argument --coordinator: process 0 could not join the run at localhost:" in done.stderr
    assert "within --connect-timeout 3 s" in done.stderr
    assert time.perf_counter() - start < 60


def test_a_launch_of_several_tasks_is_detected(monkeypatch):
    import argparse

    from jaxleg import cli
    args = argparse.Namespace(coordinator=None, num_processes=None, process_id=None)
    for name in cli._runtime.CLUSTER_SIZES:
        monkeypatch.delenv(name, raising=False)
    assert cli._runtime.process_options(args) is None  # one process: jax.distributed is not started
    monkeypatch.setenv("SLURM_STEP_NUM_TASKS", "1")  # a batch script's own step, or srun -n 1
    assert cli._runtime.process_options(args) is None
    monkeypatch.setenv("OMPI_COMM_WORLD_SIZE", "4")  # mpirun -n 4: JAX reads the rest from the launcher
    assert cli._runtime.process_options(args) == {}
    given = argparse.Namespace(coordinator="node1:1234", num_processes=2, process_id=1)
    assert cli._runtime.process_options(given) == dict(coordinator_address="node1:1234", num_processes=2, process_id=1)
