"""A Monte Carlo output folder: one writer at a time, a pinned configuration, every file checked first.

The folder holds ``config.json`` (what defines the result), ``timing.json`` (the
compile and run time spent on it so far), ``piece_*.npz`` and ``chunk_*.npz``
(the results), and ``.lock``. A run takes an exclusive OS lock on ``.lock`` for
as long as it runs (``flock``: the kernel drops it when the process dies, so a
killed run leaves no stale lock), refuses a folder whose configuration differs
from its own, and reads every existing result file before it computes anything,
so that a damaged file is reported at once and not after hours of work.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import re
import zipfile
from pathlib import Path
from typing import Iterator

from jaxleg._io import write_atomic

LOCK = ".lock"
CONFIG = "config.json"
TIMING = "timing.json"


class FolderError(ValueError):
    """The folder cannot be used as asked; the message names the file and what to do. ``holder``: the pid that
    holds the lock, where that is why."""

    holder: str | None = None


@contextlib.contextmanager
def exclusive(out: Path, lock: str = LOCK) -> Iterator[None]:
    """Hold the folder's lock (the file ``lock`` in it) for the block: a second process is refused at once, naming
    the holder's pid."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FolderError(f"{out} is a file; expected a folder (or a path to create one at)")
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd = os.open(out / lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o666)  # never through a link
    except OSError as error:
        if error.errno == errno.ELOOP:
            raise FolderError(f"{out / lock} is a symbolic link; nothing is written through one: remove it, or use "
                              "another folder") from None
        raise FolderError(f"{out}: cannot write there ({error.strerror or error}); use another folder") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as error:
        holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
        os.close(fd)
        if error.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            raise FolderError(f"{out / lock}: cannot lock it ({error.strerror}); use another folder") from None
        in_use = FolderError(f"{out} is in use by another Monte Carlo run (pid {holder}); wait for it to finish, "
                             "or use another folder")
        in_use.holder = holder
        raise in_use from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


# the temporaries write_atomic leaves beside the files a run writes (".NAME.<random>.tmp"), and nothing else
_OWN_TEMPORARY = re.compile(r"^\.(\.config\.json\.staged\.tmp|config\.json|timing\.json|legs\.npz|identifiability\.npz|"
                            r"summary\.json|montecarlo\.png|piece_\d{5}_\d{3}\.npz|chunk_\d{5}\.npz)\.[^/]+\.tmp$")


def remove_stale_temporaries(out: Path) -> None:
    """Delete what a killed write of this program left behind (``write_atomic``'s temporary files of the names a
    run writes, and no other file: a user's own ``.notes.tmp`` stays); call it under the lock."""
    for tmp in Path(out).glob(".*.tmp"):
        if _OWN_TEMPORARY.match(tmp.name):
            tmp.unlink(missing_ok=True)


def differences(found: dict, wanted: dict, prefix: str = "") -> list[str]:
    keys = sorted(set(found) | set(wanted))
    diff = []
    for key in keys:
        a, b = found.get(key, "<absent>"), wanted.get(key, "<absent>")
        if isinstance(a, dict) and isinstance(b, dict):
            diff += differences(a, b, f"{prefix}{key}.")
        elif a != b:
            diff.append(f"{prefix}{key}")
    return diff


def read_json(path: Path) -> dict:
    """A JSON file written by this module; FolderError naming it if it is damaged."""
    try:
        value = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise FolderError(f"{path} is damaged ({type(error).__name__}); delete the folder and rerun, or use "
                          "another folder") from None
    if not isinstance(value, dict):
        raise FolderError(f"{path} is damaged (not a JSON object); delete the folder and rerun, or use another folder")
    return value


def check_config(out: Path, wanted: dict, results: list[Path]) -> bool:
    """Refuse a folder pinned to another configuration, or holding results without one; True if still unpinned."""
    path = Path(out) / CONFIG
    if not path.exists():
        if results:
            raise FolderError(f"{out} holds results ({results[0].name}, ...) but no {CONFIG}: their configuration "
                              "is unknown, so they cannot be resumed; use another folder")
        return True
    found = read_json(path)
    wanted = json.loads(json.dumps(wanted))  # tuples as lists, as they were stored
    if found != wanted:
        raise FolderError(f"{out} holds a Monte Carlo run with another configuration (differs in "
                          f"{differences(found, wanted)}); use a new folder or delete this one")
    return False


def stamp(wanted: dict) -> str:
    """What identifies a configuration inside each result file: the hash of its config.json."""
    return hashlib.sha256(json.dumps(json.loads(json.dumps(wanted)), sort_keys=True).encode()).hexdigest()[:16]


def check_stamp(path: Path, arrays: dict, wanted: str) -> None:
    """FolderError where a result file was written under another configuration than the folder's."""
    if str(arrays["config"]) != wanted:
        raise FolderError(f"{path} was written for another configuration than the folder's {CONFIG} (a file of "
                          "another run, copied or linked here?); delete it to recompute that chunk, or use another "
                          "folder")


def pin_config(out: Path, wanted: dict) -> None:
    """Write config.json atomically and exclusively: never over an existing one."""
    path = Path(out) / CONFIG
    staged = Path(out) / f".{CONFIG}.staged.tmp"
    write_atomic(staged, lambda f: f.write(json.dumps(wanted, indent=2).encode()))
    try:
        os.link(staged, path)  # fails if config.json appeared meanwhile
    except FileExistsError:
        raise FolderError(f"{path} appeared while this run started; use another folder") from None
    finally:
        staged.unlink(missing_ok=True)


def load_npz(path: Path, fields: dict[str, tuple]) -> dict:
    """Every array of a result file, checked against {name: leading shape}; FolderError naming the file if not.

    The file is read whole and closed (one open file at a time, whatever the folder's size).
    """
    advice = "delete it to recompute that chunk, or use another folder"
    try:
        with open(path, "rb") as f, zipfile.ZipFile(f) as archive:
            names = {n[:-4] for n in archive.namelist() if n.endswith(".npy")}
            import numpy as np
            with np.load(f, allow_pickle=False) as data:
                arrays = {k: data[k] for k in names}
    except Exception as error:  # zip, npy header and short-read errors all mean the same: damaged
        raise FolderError(f"{path} is damaged or truncated ({type(error).__name__}); {advice}") from None
    missing = sorted(set(fields) - set(arrays))
    if missing:
        raise FolderError(f"{path} lacks {missing}: written by another jaxleg version, or damaged; {advice}")
    for name, lead in fields.items():
        if arrays[name].shape[:len(lead)] != tuple(lead):
            raise FolderError(f"{path}: {name} has shape {arrays[name].shape}, expected leading {tuple(lead)}; "
                              f"{advice}")
    return arrays


def write_json(path: Path, value: dict) -> None:
    write_atomic(path, lambda f: f.write(json.dumps(value, indent=2).encode()))
