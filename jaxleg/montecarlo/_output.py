"""A run's output folder: what pins it, its files (pieces, chunks, the leg table), resuming, writing as it goes."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from jaxleg import _distributed, _folder, _identifiable
from jaxleg._io import write_atomic
from jaxleg._loop_config import LoopSettings
from jaxleg._params import LegParams
from jaxleg._reports import versions
from jaxleg.montecarlo._config import ERROR_STRIDE, MonteCarloConfig, as_json, settings_json
from jaxleg.montecarlo._stats import LegStats, Partial
from jaxleg.montecarlo._summary import leg_table


def pinned(config: MonteCarloConfig, p_nom: LegParams, reference, settings: LoopSettings) -> dict:
    """What DIR/config.json holds: everything that defines the result, exact (floats as float64 values)."""
    found = versions(("mujoco-mjx",) if config.loop.plant == "mjx" else ())
    robot = getattr(p_nom, "robot", None)  # a robot's structure: a resume on another tree is refused, naming it
    return {**config.to_json(), "dtype": np.dtype(p_nom.mass.dtype).name, "settings": settings_json(settings),
            "p_nom": as_json(p_nom), "reference": {"type": type(reference).__name__, **as_json(reference)},
            "platform": jax.devices()[0].platform, "versions": found,
            **({"robot": {"name": robot.name, "digest": robot.digest()}} if robot else {})}


IDENTIFIABILITY = "identifiability.npz"  # a finished run's WellDetermined, beside legs.npz


def read_well_determined(out: Path) -> _identifiable.WellDetermined:
    """The well-determined directions a finished run in folder out judged its legs by (its identifiability.npz)."""
    arrays = _folder.load_npz(Path(out) / IDENTIFIABILITY, {f: () for f in _identifiable.WellDetermined._fields})
    return _identifiable.WellDetermined(
        arrays["singular_values"], arrays["directions"], float(arrays["cutoff"]), arrays["well_determined"],
        float(arrays["period_s"]))


def piece_path(out: Path, i: int, j: int) -> Path:
    return out / f"piece_{i:05d}_{j:03d}.npz"


def chunk_path(out: Path, i: int) -> Path:
    return out / f"chunk_{i:05d}.npz"


def read_stats(out: Path, n_chunks: int) -> LegStats:
    """The per-leg statistics of a finished run in folder out (its n_chunks chunk files), legs in order.

    Each chunk file is read whole and closed before the next is opened.
    """
    chunks = [_folder.load_npz(chunk_path(Path(out), i), {k: () for k in LegStats._fields}) for i in range(n_chunks)]
    return LegStats(**{k: np.concatenate([c[k] for c in chunks]) for k in LegStats._fields})


class Layout(NamedTuple):
    """How a run is cut: legs into chunks, each chunk into rounds of `width` legs, time into pieces."""

    n_chunks: int
    width: int  # legs per round: one block on each device
    times: list  # (k0, n) of each time chunk

    chunk: int  # legs per chunk
    total: int  # legs of the run

    @property
    def n_steps(self) -> int:
        k0, n = self.times[-1]
        return k0 + n

    def legs(self, i: int) -> tuple[int, int]:
        """The legs lo..hi - 1 of chunk i."""
        return i * self.chunk, min(self.total, (i + 1) * self.chunk)

    def rows(self, i: int) -> np.ndarray:
        """The legs of chunk i's rounds, (rounds, width), the last round padded with the chunk's last leg."""
        lo, hi = self.legs(i)
        rounds = -(-(hi - lo) // self.width)
        return np.minimum(np.arange(lo, lo + rounds * self.width), hi - 1).reshape(-1, self.width)


def check_results(out: Path, layout: Layout, n_hist: int, n_state: int, stamp: str) -> dict:
    """Read every existing piece and chunk file (FolderError naming a damaged one, or one of another configuration
    than ``stamp``); {chunk: time chunks done}. A piece holds each leg's state, so any device layout resumes it."""
    done = {}
    for i in range(layout.n_chunks):
        lo, hi = layout.legs(i)
        size = hi - lo
        if chunk_path(out, i).exists():
            fields = {k: (size,) for k in LegStats._fields}
            arrays = _folder.load_npz(chunk_path(out, i), {**fields, "legs": (size,), "rel_error": (size, n_hist),
                                                            "well_determined_error": (size, n_hist), "config": ()})
            _folder.check_stamp(chunk_path(out, i), arrays, stamp)
            if not np.array_equal(arrays["legs"], np.arange(lo, hi)):
                raise _folder.FolderError(f"{chunk_path(out, i)} holds other legs than {lo}..{hi - 1}; delete it to "
                                          "recompute that chunk, or use another folder")
            done[i] = len(layout.times)
            continue
        pieces = [j for j in range(len(layout.times)) if piece_path(out, i, j).exists()]
        if pieces:
            j = max(pieces)
            fields = {f"part_{f}": (size,) for f in Partial._fields}
            fields.update({f"state_{n}": (size,) for n in range(n_state)}, config=())
            _folder.check_stamp(piece_path(out, i, j), _folder.load_npz(piece_path(out, i, j), fields), stamp)
            done[i] = j + 1
    return done


def estimate_bytes(config: MonteCarloConfig, n_params: int, itemsize: int) -> int:
    """A lower bound on the memory a run needs at once: every leg's parameters and history, one piece's logs."""
    n_hist = -(-config.loop.n_steps // ERROR_STRIDE)
    per_leg = 31 + 2 * n_hist + 5 * n_params + 30  # parameters, two error histories, estimate, truth and state
    span = config.execution.time_chunk or config.loop.n_steps
    per_step = 12 + 2 * n_params  # what one leg's Log keeps per control step for its statistics
    legs, chunk = config.population.legs, config.execution.chunk
    return itemsize * (legs * per_leg + min(chunk, legs) * span * per_step)


def available_bytes() -> int:
    """Memory a run can use: the device's on an accelerator, the host's physical memory on a CPU."""
    device = jax.devices()[0]
    if device.platform != "cpu":
        stats = device.memory_stats() or {}
        if "bytes_limit" in stats:
            return int(stats["bytes_limit"])
    import os
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


class RunFolder:
    """A run's folder for the whole run: locked by process 0, checked before any work, pinned with its first
    result, every file written atomically by process 0 (the other processes of a run write nothing).

    ``timing`` is the folder's total over every run that computed it (compile_s, run_s, plant_steps)."""

    def __init__(self, out: Path, wanted: dict, stamp: str):
        self.out, self.wanted, self.stamp, self.lead = Path(out), wanted, stamp, _distributed.lead()
        self._hold = contextlib.ExitStack()
        self.unpinned, self.timing = True, {}

    def __enter__(self) -> "RunFolder":
        def open_folder() -> dict:
            self._hold.enter_context(_folder.exclusive(self.out))
            _folder.remove_stale_temporaries(self.out)
            results = sorted(self.out.glob("piece_*.npz")) + sorted(self.out.glob("chunk_*.npz"))
            unpinned = _folder.check_config(self.out, self.wanted, results)
            path = self.out / _folder.TIMING
            timing = ({"compile_s": 0.0, "run_s": 0.0, "plant_steps": 0} if unpinned or not path.exists()
                      else _folder.read_json(path))
            return {"unpinned": unpinned, "timing": timing}
        opened = _distributed.from_lead(open_folder, (_folder.FolderError,))
        self.unpinned, self.timing = opened["unpinned"], opened["timing"]
        return self

    def __exit__(self, *exc) -> None:
        self._hold.close()

    def done(self, layout: Layout, n_state: int) -> dict:
        """{chunk: time chunks done}, every existing file read first (``check_results``)."""
        n_hist = -(-layout.n_steps // ERROR_STRIDE)
        check = lambda: {"done": list(check_results(self.out, layout, n_hist, n_state, self.stamp).items())}
        return dict(_distributed.from_lead(check, (_folder.FolderError,))["done"])

    def _write(self, path: Path, **arrays) -> None:
        if not self.lead:
            return
        if self.unpinned:  # the configuration is pinned with the first result, exclusively
            _folder.pin_config(self.out, self.wanted)
            self.unpinned = False
        write_atomic(path, lambda f: np.savez(f, **arrays))
        _folder.write_json(self.out / _folder.TIMING, self.timing)

    def _drop_piece(self, i: int, j: int) -> None:
        if j >= 0 and self.lead:
            piece_path(self.out, i, j).unlink(missing_ok=True)

    def write_piece(self, i: int, j: int, part: Partial, state: list) -> None:
        """Chunk i's statistics and each leg's state (the state's leaves, legs leading) after time chunk j."""
        self._write(piece_path(self.out, i, j), **{f"part_{f}": v for f, v in part._asdict().items()},
                    **{f"state_{n}": x for n, x in enumerate(state)}, config=np.array(self.stamp))
        self._drop_piece(i, j - 1)

    def read_piece(self, i: int, j: int) -> tuple[Partial, list]:
        """What ``write_piece(i, j, ...)`` wrote: (statistics, state leaves)."""
        saved = _folder.load_npz(piece_path(self.out, i, j), {})
        n_state = sum(1 for name in saved if name.startswith("state_"))
        return (Partial(**{f: saved[f"part_{f}"] for f in Partial._fields}),
                [saved[f"state_{n}"] for n in range(n_state)])

    def write_chunk(self, i: int, j: int, legs: np.ndarray, stats: LegStats) -> None:
        """Chunk i's final statistics (its legs' indices beside them) after its last time chunk j."""
        self._write(chunk_path(self.out, i), legs=legs, config=np.array(self.stamp), **stats._asdict())
        self._drop_piece(i, j - 1)

    def finish(self, n_chunks: int, well: _identifiable.WellDetermined, finish, report: dict) -> LegStats:
        """Process 0 writes identifiability.npz and legs.npz and calls ``finish(stats, report)``; every process
        returns the LegStats of all legs, as the folder holds them."""
        if self.lead:
            stats = read_stats(self.out, n_chunks)
            write_atomic(self.out / IDENTIFIABILITY, lambda f: np.savez(f, **well._asdict()))
            write_atomic(self.out / "legs.npz", lambda f: np.savez(f, **leg_table(stats)))
            if finish is not None:
                finish(stats, report)
        _distributed.barrier("jaxleg: the Monte Carlo's files are written")
        return stats if self.lead else read_stats(self.out, n_chunks)
