"""The result cache of a sweep: keys, the code version, verified entries and the lock.

``OUT/cache/<key>.json`` holds one computation's row: ``key = sha256(spec, code
version)``, the code version being a hash of the contents of every ``.py`` file of the
installed ``trajopt`` package, computed once per process. A cache file is written
atomically (:func:`write_entry`: a temporary file and a rename) as ``{"format", "key",
"code_version", "spec", "row", "checksum"}``, the checksum being the sha256 of the
canonical JSON of the other five together (:func:`entry_checksum`): it binds the row to
its key, spec and code version, so that a row and its checksum moved to another entry
(two entries' rows swapped, an entry copied under another key and spec) no longer
verify. It is not fsynced: a killed sweep loses nothing the kernel has accepted, and an
entry damaged by a power loss fails verification and is recomputed (below), so a
per-entry fsync (two of them, longer than a DP run) would buy nothing.

:func:`read_entry` trusts an entry only if everything agrees: the format, the key in the
file with the file's name and with the key asked for, the spec in the file with the spec
asked for (and the key recomputed from it), the code version, and the checksum; the
engine then uses the row only if it also fits its spec
(:func:`trajopt.studies.tasks.row_misfit`: the spec the row states, its code version,
its waypoint count). Anything else (a file copied over another, two entries' rows
swapped, truncated, edited, or left by other code) is *invalid*: the computation runs
again and the sweep counts it (:attr:`~trajopt.studies.engine.SweepResult.n_recomputed`).
The checksum holds no secret: it catches accidents and misplaced entries, not a forger
who recomputes it; the fit of the row to its spec still catches a forged row of another
computation, though not forged numbers.

:func:`sweep_lock` keeps one sweep per output folder: ``OUT/.lock``, the operating
system's lock on that file (``filelock.FileLock``: ``flock``, or ``msvcrt.locking`` on
Windows), taken without waiting and held for the whole run; the holder writes its pid to
``OUT/.lock.pid``. A second sweep on the same folder is refused at once
(:class:`SweepLockedError`, naming that pid) rather than made to wait: waiting would look
like a hang, and the refused run loses nothing, since rerunning it after the first one
finishes finds every result in the cache. The operating system drops the lock when its
process dies, so a killed sweep leaves no stale lock (a lock file whose existence is the
lock would stay behind: where the file system has no such lock, taking it raises instead).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import secrets
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from filelock import FileLock, Timeout

from trajopt.errors import TrajoptError
from trajopt.util.caches import cached

__all__ = [
    "CACHE_FORMAT",
    "SweepLockedError",
    "canonical_json",
    "code_version",
    "entry_checksum",
    "read_entry",
    "sweep_lock",
    "task_key",
    "write_entry",
]

#: Format version of a cache file (bump when the entry or row layout changes).
CACHE_FORMAT = 3
#: Name of the lock file in the output folder.
LOCK_NAME = ".lock"
#: Name of the file beside it where the lock's holder writes its pid.
HOLDER_NAME = LOCK_NAME + ".pid"


@cached(1, "no argument: hashed once per process")
def code_version() -> str:
    """sha256 of the installed ``trajopt`` package's ``.py`` files (paths and contents).

    Computed once per process: a sweep keys every result with the code that produced it.
    """
    root = Path(__file__).resolve().parents[1]  # the trajopt package
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        h.update(path.relative_to(root).as_posix().encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def task_key(spec: dict[str, Any], version: str | None = None) -> str:
    """Cache key of a spec: sha256 of its canonical JSON and the code version."""
    payload = json.dumps(
        {"spec": spec, "code_version": code_version() if version is None else version},
        sort_keys=True,
        separators=(",", ":"),
    )
    return hashlib.sha256(payload.encode()).hexdigest()


def canonical_json(value: Any) -> str:
    """The canonical JSON of ``value`` (sorted keys, no spaces): what keys and checksums hash."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def entry_checksum(key: str, spec: Any, row: Any, version: str) -> str:
    """sha256 of the canonical JSON of an entry's format, key, code version, spec and row.

    Raises ``TypeError`` or ``ValueError`` for a spec or row that is not plain JSON.
    """
    payload = {
        "format": CACHE_FORMAT,
        "key": key,
        "code_version": version,
        "spec": spec,
        "row": row,
    }
    return hashlib.sha256(canonical_json(payload).encode()).hexdigest()


def write_entry(
    cache_dir: Path, key: str, spec: dict[str, Any], row: dict[str, Any], version: str
) -> Path:
    """Write the cache entry of one computation atomically; return its path.

    A temporary file beside it (created with mode 0o666, so the umask applies) renamed
    over it: readers see the whole entry or none. No fsync: see the module docstring.
    """
    path = cache_dir / f"{key}.json"
    text = canonical_json(
        {
            "format": CACHE_FORMAT,
            "key": key,
            "code_version": version,
            "spec": spec,
            "row": row,
            "checksum": entry_checksum(key, spec, row, version),
        }
    )
    cache_dir.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def read_entry(
    cache_dir: Path, key: str, spec: dict[str, Any], version: str
) -> tuple[dict[str, Any] | None, bool]:
    """The cached row of ``key``, verified; and whether an invalid entry was found.

    Returns
    -------
    row : dict or None
        The row, if the entry exists and every check passes (see the module docstring).
    invalid : bool
        Whether an entry exists but failed a check (it is then recomputed and
        overwritten). A missing file is not invalid.
    """
    path = cache_dir / f"{key}.json"
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None, False
    except (OSError, ValueError):
        return None, True  # unreadable or not UTF-8
    try:
        data = json.loads(text)
    except (ValueError, RecursionError):
        return None, True
    if not isinstance(data, dict):
        return None, True
    row = data.get("row")
    try:
        ok = (
            data.get("format") == CACHE_FORMAT
            and data.get("key") == key == path.stem
            and data.get("code_version") == version
            and isinstance(row, dict)
            and canonical_json(data.get("spec")) == canonical_json(spec)
            and task_key(data["spec"], version) == key
            and data.get("checksum")
            == entry_checksum(data["key"], data["spec"], row, data["code_version"])
        )
    except (TypeError, ValueError):  # a spec or row that is not plain JSON
        ok = False
    return (row, False) if ok else (None, True)


class SweepLockedError(TrajoptError):
    """Another sweep holds the output folder's lock."""


_held: dict[Path, FileLock] = {}  # lock path -> its lock, held by this process
_held_guard = threading.Lock()


@contextlib.contextmanager
def sweep_lock(out_dir: str | os.PathLike[str]) -> Iterator[Path]:
    """Hold ``OUT/.lock`` for the duration of a sweep; yield its path.

    Re-entrant within one process (the command line holds it around the sweep and the
    report, :func:`~trajopt.studies.engine.run_studies` takes it again).

    Raises
    ------
    SweepLockedError
        If another process holds the lock: naming the lock file and its holder's pid.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = (out / LOCK_NAME).resolve()
    holder = path.with_name(HOLDER_NAME)
    with _held_guard:
        lock = _held.get(path)
        if lock is not None:
            lock.acquire()  # held here already: counts one more level
        else:
            lock = FileLock(path, thread_local=False, blocking=False, fallback_to_soft=False)
            try:
                lock.acquire()
            except Timeout:
                raise SweepLockedError(
                    f"another trajopt sweep (pid {_holder(holder)}) is writing to {out}: {path} "
                    "is locked; wait for it to finish (this run would then find its results "
                    "cached) or give another --out"
                ) from None
            try:
                holder.write_text(f"{os.getpid()}\n", encoding="utf-8")
            except BaseException:
                lock.release()
                raise
            _held[path] = lock
    try:
        yield path
    finally:
        with _held_guard:
            lock.release()  # the last level releases the operating system's lock
            if not lock.is_locked:
                del _held[path]


def _holder(pid_file: Path) -> str:
    """The pid a lock's holder wrote, or ``unknown`` (not written yet, or unreadable)."""
    try:
        return pid_file.read_text(encoding="utf-8").strip() or "unknown"
    except (OSError, ValueError):
        return "unknown"
