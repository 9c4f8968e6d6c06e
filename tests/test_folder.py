"""The Monte Carlo folder under concurrency and damage: one writer, damaged files named before any work."""

import json
import os
import stat
import subprocess
import sys
import time

import numpy as np
import pytest

import jaxleg
from jaxleg import _folder, montecarlo

P_NOM = jaxleg.LegParams.default()
REF = jaxleg.default_multisine()
SETTINGS = jaxleg.LoopSettings.default(p0=1e4)
CONFIG = montecarlo.MonteCarloConfig.make(jaxleg.LoopConfig(n_steps=40), legs=4, spread=0.2, tol=0.05, chunk=2,
                                            seed=1, time_chunk=20, hold=10)


class _Stop(Exception):
    pass


def _run(out, **kwargs):
    return montecarlo.run_monte_carlo(CONFIG, P_NOM, REF, SETTINGS, out, progress=False, **kwargs)


def _interrupted(out, at=(1, 0)):
    """A folder with chunk 0 done and chunk 1's first piece written."""
    def stop(i, j):
        if (i, j) == at:
            raise _Stop
    with pytest.raises(_Stop):
        _run(out, after_write=stop)


HOLDER = """
import sys, time
from jaxleg import _folder
with _folder.exclusive(sys.argv[1]):
    print("locked", flush=True)
    time.sleep(60)
"""


def test_a_second_process_is_refused_at_once_naming_the_holder(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        start = time.perf_counter()
        with pytest.raises(jaxleg.montecarlo.FolderError, match=rf"in use by another Monte Carlo run \(pid {holder.pid}\)"):
            _run(tmp_path)
        assert time.perf_counter() - start < 30  # refused before any compile
        assert not list(tmp_path.glob("*.npz")) and not (tmp_path / "config.json").exists()
    finally:
        holder.kill()
        holder.wait()
    _run(tmp_path)  # a killed holder leaves no stale lock


def test_damaged_files_are_named_before_any_work(tmp_path):
    _interrupted(tmp_path)
    piece, chunk = tmp_path / "piece_00001_000.npz", tmp_path / "chunk_00000.npz"
    timing = json.loads((tmp_path / "timing.json").read_text())
    for damaged in (piece, chunk):
        original = damaged.read_bytes()
        damaged.write_bytes(original[:len(original) // 2])
        called = []
        with pytest.raises(jaxleg.montecarlo.FolderError) as error:
            _run(tmp_path, after_write=lambda i, j: called.append((i, j)))
        message = str(error.value)
        assert str(damaged) in message and "delete it" in message and "allow_pickle" not in message
        assert called == [] and json.loads((tmp_path / "timing.json").read_text()) == timing  # nothing computed
        damaged.write_bytes(original)
    config = tmp_path / "config.json"
    original = config.read_text()
    config.write_text(original[:40])
    with pytest.raises(jaxleg.montecarlo.FolderError, match="config.json is damaged"):
        _run(tmp_path)
    config.write_text(original)
    stats, _ = _run(tmp_path)  # mended, it resumes
    assert stats.final_rel_error.shape == (4,)


def test_results_without_config_are_refused_and_stale_temporaries_removed(tmp_path):
    _interrupted(tmp_path)
    (tmp_path / "config.json").unlink()
    with pytest.raises(jaxleg.montecarlo.FolderError, match="holds results .* but no config.json"):
        _run(tmp_path)
    other = tmp_path.parent / f"{tmp_path.name}_b"
    _interrupted(other)
    (other / ".chunk_00001.npz.abc123.tmp").write_bytes(b"half a file")  # what a killed write leaves
    _run(other)
    assert not list(other.glob(".*.tmp"))


def test_a_rerun_of_a_finished_folder_keeps_its_timing_and_files_are_readable_by_all(tmp_path):
    stats, timing = _run(tmp_path)
    summary = montecarlo.summarise(stats, CONFIG, SETTINGS, timing, {})
    again, timing_again = _run(tmp_path)
    assert timing_again == timing and timing["run_s"] > 0 and timing["plant_steps"] == 4 * 40 * 10
    assert montecarlo.summarise(again, CONFIG, SETTINGS, timing_again, {})["plant_steps_per_s"] == \
        summary["plant_steps_per_s"]
    umask = os.umask(0)
    os.umask(umask)
    for name in ("chunk_00000.npz", "legs.npz", "config.json", "timing.json"):
        mode = stat.S_IMODE((tmp_path / name).stat().st_mode)
        assert mode == 0o666 & ~umask, (name, oct(mode))


READER = """
import resource, sys
import numpy as np
from jaxleg import _folder, montecarlo
resource.setrlimit(resource.RLIMIT_NOFILE, (256, 256))
stats = montecarlo.read_stats(sys.argv[1], int(sys.argv[2]))
print(stats.final_rel_error.shape[0])
"""


def test_thousands_of_chunks_are_read_within_a_small_file_limit(tmp_path):
    n = 2000
    fields = {f: np.zeros((1, 2)) if f in ("rel_error", "com_distance", "true_com_distance") else np.zeros(1)
              for f in montecarlo.LegStats._fields}
    for i in range(n):
        np.savez(tmp_path / f"chunk_{i:05d}.npz", legs=np.array([i]), **fields)
    done = subprocess.run([sys.executable, "-c", READER, str(tmp_path), str(n)], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == str(n)


def test_the_command_line_refuses_a_busy_folder_in_one_line(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        done = subprocess.run([sys.executable, "-m", "jaxleg", "montecarlo", "--legs", "2", "--duration", "1",
                               "--out", str(tmp_path)], capture_output=True, text=True, timeout=300,
                              env={**os.environ, "JAXLEG_CACHE_DIR": os.environ["JAXLEG_CACHE_DIR"]})
    finally:
        holder.kill()
        holder.wait()
    err = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(err) == 1 and "--out" in err[0] and f"pid {holder.pid}" in err[0], err


def test_the_lock_is_never_opened_through_a_link(tmp_path):
    outside = tmp_path / "precious.txt"
    outside.write_text("keep me\n")
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / _folder.LOCK).symlink_to(outside)
    with pytest.raises(ValueError, match="is a symbolic link; nothing is written through one"):
        with _folder.exclusive(folder):
            pass
    assert outside.read_text() == "keep me\n"
    dangling = tmp_path / "run2"
    dangling.mkdir()
    (dangling / _folder.LOCK).symlink_to(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="symbolic link"):
        with _folder.exclusive(dangling):
            pass
    assert not (tmp_path / "nowhere").exists()  # a dangling link's target is not created


def test_only_this_program_s_temporaries_are_removed(tmp_path):
    ours = [".legs.npz.k3j2.tmp", ".chunk_00001.npz.a1.tmp", ".piece_00000_002.npz.b2.tmp", ".config.json.staged.tmp",
            "..config.json.staged.tmp.c3.tmp", ".timing.json.d4.tmp", ".summary.json.e5.tmp", ".montecarlo.png.f6.tmp",
            ".identifiability.npz.g7.tmp"]
    theirs = [".notes.tmp", ".mine.legs.npz.tmp", ".legs.npz.tmp.keep", "legs.npz.x.tmp"]
    for name in ours + theirs:
        (tmp_path / name).write_text("x")
    _folder.remove_stale_temporaries(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(theirs)


def test_a_chunk_or_piece_of_another_configuration_is_refused(tmp_path):
    """Copied or linked in from a run of another seed: refused naming the file, before any work."""
    ours, theirs = tmp_path / "ours", tmp_path / "theirs"
    _interrupted(ours)
    other = CONFIG.replace(seed=2)
    with pytest.raises(_Stop):
        montecarlo.run_monte_carlo(other, P_NOM, REF, SETTINGS, theirs, progress=False,
                                     after_write=lambda i, j: (_ for _ in ()).throw(_Stop) if (i, j) == (1, 0) else 0)
    for name, bring in (("chunk_00000.npz", lambda a, b: b.write_bytes(a.read_bytes())),
                        ("piece_00001_000.npz", lambda a, b: b.symlink_to(a))):
        kept = (ours / name).read_bytes()
        (ours / name).unlink()
        bring(theirs / name, ours / name)
        called = []
        with pytest.raises(jaxleg.montecarlo.FolderError, match=rf"{name} was written for another configuration"):
            _run(ours, after_write=lambda i, j: called.append((i, j)))
        assert called == []
        (ours / name).unlink()
        (ours / name).write_bytes(kept)
    stats, _ = _run(ours)
    assert stats.final_rel_error.shape == (4,)
