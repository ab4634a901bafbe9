"""The process that runs hostile probes, one request at a time, for a parent that kills it
when a probe hangs (:mod:`hostile_runner`).

Each request is one JSON line on stdin and gets one JSON line back on the stdout this
process started with (kept on a private descriptor: while a probe runs, descriptors 1 and
2 point at files, so a backend printing from C cannot garble the replies). A request is

- ``{"cli": [argv...], "cwd": folder}``: ``trajopt.cli.main(argv)`` in this process, its
  Python-level stdout and stderr captured apart from what C code writes to descriptors 1
  and 2; the reply holds the exit status and the four texts;
- ``{"python": source, "cwd": folder}``: ``source`` executed with ``trajopt``, ``np``,
  ``math``, ``json``, ``pickle`` and ``Path`` in its namespace; the reply holds the value
  it leaves in ``result`` (JSON-ready), or the exception it raised (its class's MRO names,
  its message and its traceback).

Each probe runs with a fresh registry of the warnings shown, so a warning reaches its output
as it would in a new ``trajopt`` process. Run as a script; it imports ``trajopt`` from
``PYTHONPATH`` (the checkout under test).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import pickle
import sys
import tempfile
import time
import traceback
import warnings
from pathlib import Path
from typing import Any


@contextlib.contextmanager
def _descriptors_captured(texts: dict[str, str]) -> Any:
    """Point descriptors 1 and 2 at temporary files; their text lands in ``texts``."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    files = {fd: tempfile.TemporaryFile() for fd in (1, 2)}
    try:
        for fd, f in files.items():
            os.dup2(f.fileno(), fd)
        yield
    finally:
        for fd, f in files.items():
            os.dup2(saved[fd], fd)
            os.close(saved[fd])
            f.seek(0)
            texts[{1: "fd_out", 2: "fd_err"}[fd]] = f.read().decode("utf-8", "replace")
            f.close()


def _run_cli(argv: list[str]) -> dict[str, Any]:
    from trajopt.cli import main

    out, err = io.StringIO(), io.StringIO()
    reply: dict[str, Any] = {}
    with _descriptors_captured(reply):
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                reply["code"] = main(list(argv))
            except SystemExit as exc:  # main must return its status, never exit itself
                reply["code"] = f"SystemExit({exc.code!r})"
            except BaseException as exc:  # whatever escaped main is the finding
                reply["escaped"] = f"{type(exc).__name__}: {exc}"
                reply["traceback"] = traceback.format_exc()
    reply["out"], reply["err"] = out.getvalue(), err.getvalue()
    return reply


def _run_python(source: str) -> dict[str, Any]:
    import numpy as np

    import trajopt

    ns: dict[str, Any] = {
        "trajopt": trajopt, "np": np, "math": math, "json": json, "pickle": pickle, "Path": Path,
    }  # fmt: skip
    reply: dict[str, Any] = {}
    with _descriptors_captured(reply):
        try:
            exec(compile(source, "<probe>", "exec"), ns)
            reply["value"] = ns.get("result")
        except BaseException as exc:  # the probe's outcome, reported
            reply["raised"] = [c.__name__ for c in type(exc).__mro__]
            reply["message"] = str(exc)
            reply["traceback"] = traceback.format_exc()
    return reply


def main() -> None:
    replies = os.fdopen(os.dup(1), "w", encoding="utf-8")
    for line in sys.stdin:
        request = json.loads(line)
        os.chdir(request.get("cwd") or os.getcwd())
        start = time.perf_counter()
        # a fresh registry of shown warnings, as in a new process: each warning is shown
        # once per probe, not once per worker
        with warnings.catch_warnings():
            if "cli" in request:
                reply = _run_cli(request["cli"])
            else:
                reply = _run_python(request["python"])
        reply["seconds"] = time.perf_counter() - start
        replies.write(json.dumps(reply, default=repr) + "\n")
        replies.flush()


if __name__ == "__main__":
    main()
