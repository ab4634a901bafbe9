"""Files and terminals: atomic writes, strict JSON reading, progress lines.

Writes go through a temporary file in the target's folder and a rename, so a reader
never sees a half-written file; the file gets the permissions of the process's umask
(``0o666 & ~umask``, as ``open`` would give), not the ``0600`` of a private temporary.

:func:`loads_json` is the one JSON reader of user input: it refuses, with one line, a
text above :data:`MAX_JSON_BYTES`, a number of more than :data:`MAX_JSON_DIGITS`
characters and nesting deeper than :data:`MAX_JSON_DEPTH`, before the parser could
run out of memory or recursion on them, and an object that gives one key twice (which
JSON parsers otherwise resolve silently to the last value).
"""

from __future__ import annotations

import json
import math
import os
import re
import secrets
from collections.abc import Mapping
from enum import Enum
from pathlib import Path
from typing import IO, Any

import numpy as np

from trajopt.errors import TrajoptError

__all__ = [
    "MAX_JSON_BYTES",
    "MAX_JSON_DEPTH",
    "MAX_JSON_DIGITS",
    "JSONInputError",
    "is_terminal",
    "jsonable",
    "loads_json",
    "read_json",
    "save_figure_atomic",
    "write_json_atomic",
    "write_progress",
    "write_text_atomic",
]

#: Largest JSON input read [bytes] (64 MiB: a network at the cap of a million points).
MAX_JSON_BYTES = 64 << 20
#: Longest number literal accepted in JSON input [characters].
MAX_JSON_DIGITS = 100
#: Deepest nesting of arrays and objects accepted in JSON input.
MAX_JSON_DEPTH = 64


class JSONInputError(TrajoptError):
    """JSON input that is malformed or beyond the reader's limits."""


# ---------------------------------------------------------------------------- writing
def _open_temp(target: Path, binary: bool) -> tuple[IO[Any], Path]:
    """A new temporary file beside ``target``, created with mode 0o666 so the umask applies."""
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise NotADirectoryError(
            20, "Not a directory (a file is in the way)", str(target.parent)
        ) from None
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        tmp = target.with_name(f".{target.name}.{secrets.token_hex(4)}.tmp")
        try:
            fd = os.open(tmp, flags, 0o666)
        except FileExistsError:
            continue
        except OSError as exc:  # name the user's path, not the temporary one
            raise type(exc)(exc.errno, exc.strerror, str(target)) from None
        return (os.fdopen(fd, "wb") if binary else os.fdopen(fd, "w", encoding="utf-8")), tmp
    raise FileExistsError(17, "cannot create a temporary file beside it", str(target))


def _commit(tmp: Path, target: Path) -> None:
    try:
        os.replace(tmp, target)
    except OSError as exc:
        raise type(exc)(exc.errno, exc.strerror, str(target)) from None
    try:  # make the rename itself durable (best effort: not every platform opens folders)
        dfd = os.open(target.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dfd)
    except OSError:
        pass
    finally:
        os.close(dfd)


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename."""
    target = Path(path)
    fh, tmp = _open_temp(target, binary=False)
    try:
        with fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        _commit(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def save_json(path: str | os.PathLike[str], data: Any, *, mkdir: bool = False) -> None:
    """What the public ``save``/``to_json`` methods write with: :func:`write_json_atomic`,
    into an existing folder unless ``mkdir`` (as :func:`open` would refuse, but with the
    fix named).

    Raises
    ------
    TrajoptError
        If the folder of ``path`` is missing and ``mkdir`` is false.
    """
    parent = Path(path).parent
    if not mkdir and not parent.is_dir():
        raise TrajoptError(
            f"cannot write {str(path)!r}: the folder {str(parent)!r} does not exist "
            "(create it, or pass mkdir=True)"
        )
    write_json_atomic(path, data)


def write_json_atomic(path: str | os.PathLike[str], data: Any) -> None:
    """Write ``data`` as indented JSON to ``path`` atomically (NaN is refused)."""
    write_text_atomic(path, json.dumps(data, indent=2, allow_nan=False) + "\n")


def save_figure_atomic(fig: Any, path: str | os.PathLike[str], dpi: int = 120) -> Path:
    """Save a matplotlib figure as PNG through a temporary file in the same folder and a rename."""
    target = Path(path)
    fh, tmp = _open_temp(target, binary=True)
    try:
        with fh:
            fig.savefig(fh, dpi=dpi, bbox_inches="tight", format="png")
            fh.flush()
            os.fsync(fh.fileno())
        _commit(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return target


def jsonable(value: Any) -> Any:
    """Make ``value`` JSON-safe: numpy scalars and arrays to Python, NaN/inf to None."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Enum):
        return str(value.value)
    return value


# ---------------------------------------------------------------------------- reading
# A JSON string literal: its brackets do not nest.
_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)
_DEPTH_CHUNK = 1 << 22


def _max_depth(text: str) -> int:
    """Deepest nesting of ``[`` and ``{`` in JSON text (string literals skipped)."""
    data = np.frombuffer(_STRING.sub('""', text).encode("utf-8"), dtype=np.uint8)
    depth, deepest = 0, 0
    for i in range(0, data.size, _DEPTH_CHUNK):  # in chunks: a few MiB of temporaries
        b = data[i : i + _DEPTH_CHUNK]
        step = ((b == 0x5B) | (b == 0x7B)).astype(np.int32) - ((b == 0x5D) | (b == 0x7D))
        if step.size:
            run = depth + np.cumsum(step)
            deepest = max(deepest, int(run.max()))
            depth = int(run[-1])
    return deepest


class _Refused(Exception):
    """A number literal over the limit (raised from inside the parser)."""


class _Duplicate(Exception):
    """An object holding one key twice (raised from inside the parser)."""


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """An object's ``dict``, or :class:`_Duplicate` naming a key given twice."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _Duplicate(key)
        out[key] = value
    return out


def _number(kind: type) -> Any:
    def parse(text: str) -> Any:
        if len(text) > MAX_JSON_DIGITS:
            raise _Refused(text)
        return kind(text)

    return parse


def loads_json(text: str, source: str = "JSON input") -> Any:
    """Parse JSON text strictly; refuse absurd sizes with one line.

    Parameters
    ----------
    text
        The JSON text.
    source
        What it is, for the messages (``"scenario file x.json"``).

    Raises
    ------
    JSONInputError
        If the text is above :data:`MAX_JSON_BYTES`, holds a number longer than
        :data:`MAX_JSON_DIGITS` characters, nests deeper than :data:`MAX_JSON_DEPTH`,
        gives a key twice in one object (naming it), or is not valid JSON. ``NaN`` and
        ``Infinity`` are read (as floats); whoever reads the values refuses them where a
        finite number is needed.
    """
    if len(text) > MAX_JSON_BYTES:
        raise JSONInputError(f"{source} is larger than the limit of {MAX_JSON_BYTES >> 20} MiB")
    deepest = _max_depth(text)
    if deepest > MAX_JSON_DEPTH:
        raise JSONInputError(
            f"{source} nests arrays or objects {deepest} deep; the limit is {MAX_JSON_DEPTH}"
        )
    try:
        return json.loads(
            text, parse_int=_number(int), parse_float=_number(float), object_pairs_hook=_unique_keys
        )
    except _Duplicate as exc:
        raise JSONInputError(
            f"{source} gives the key {exc.args[0]!r} more than once in one object; give it once"
        ) from None
    except _Refused as exc:
        raise JSONInputError(
            f"{source} holds a number of {len(str(exc))} characters{_where(text, str(exc))}; "
            f"the limit is {MAX_JSON_DIGITS}"
        ) from None
    except json.JSONDecodeError as exc:
        raise JSONInputError(
            f"{source} is not valid JSON: {exc.msg} at line {exc.lineno}, column {exc.colno}"
        ) from None
    except RecursionError:  # nesting under the limit but beyond this interpreter's stack
        raise JSONInputError(f"{source} nests too deeply to be read") from None


def _where(text: str, literal: str) -> str:
    """Where ``literal`` first occurs in ``text``, as the parser's own errors say it
    (``at line L, column C`` after a space): its hooks see a number's text, not its place."""
    pos = text.find(literal)
    if pos < 0:
        return ""
    line = text.count("\n", 0, pos) + 1
    column = pos - (text.rfind("\n", 0, pos) + 1) + 1
    return f" at line {line}, column {column}"


def read_json(path: str | os.PathLike[str], source: str = "file") -> Any:
    """Read a JSON file with :func:`loads_json`, refusing a file too large before reading it.

    Raises
    ------
    JSONInputError
        As :func:`loads_json`, or if the file is missing, unreadable or not UTF-8; the
        message names ``source`` and the path.
    """
    p = Path(path)
    what = f"{source} {p}"
    try:
        size = p.stat().st_size
        if size > MAX_JSON_BYTES:
            raise JSONInputError(f"{what} is larger than the limit of {MAX_JSON_BYTES >> 20} MiB")
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise JSONInputError(f"{source} not found: {p}") from None
    except UnicodeDecodeError as exc:
        raise JSONInputError(
            f"{what} is not UTF-8 text (byte {exc.start} is 0x{exc.object[exc.start]:02x})"
        ) from None
    except OSError as exc:
        raise JSONInputError(f"cannot read {what}: {exc.strerror or exc}") from None
    return loads_json(text, what)


# ---------------------------------------------------------------------------- progress
#: A progress line on a stream that is not a terminal is printed every this many percent.
PROGRESS_STEP_PERCENT = 5


def is_terminal(stream: Any) -> bool:
    """Whether ``stream`` is an interactive terminal (False for a closed or fake stream)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):  # a closed or fake stream
        return False


def write_progress(stream: Any, text: str, done: int, total: int, printed: int | None) -> bool:
    """Show a progress ``text`` (``done`` of ``total``) on ``stream``; return whether it did.

    On a terminal the line is redrawn in place (carriage return). Elsewhere (a log file,
    a pipe, CI) a plain line is printed only when the progress crosses a multiple of
    :data:`PROGRESS_STEP_PERCENT` since the last printed one (``printed`` done, None for
    none yet) and at the end, so that a log gets a few lines, not one per update.
    """
    try:
        return _write_progress(stream, text, done, total, printed)
    except (OSError, ValueError):  # a closed or broken stream: progress is not worth a failure
        return False


def _write_progress(stream: Any, text: str, done: int, total: int, printed: int | None) -> bool:
    if is_terminal(stream):
        stream.write("\r" + text + ("\n" if done >= total else ""))
        stream.flush()
        return True
    step = 100 // PROGRESS_STEP_PERCENT

    def bucket(n: int) -> int:
        return n * step // total if total else step

    if printed is not None and done < total and bucket(done) <= bucket(printed):
        return False
    if printed is not None and done >= total and printed >= total:
        return False
    stream.write(text.rstrip() + "\n")
    stream.flush()
    return True
