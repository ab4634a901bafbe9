"""Running hostile probes under a hang cap, and what an outcome must look like.

A :class:`Worker` is one long-lived ``hostile_worker.py`` process (importing trajopt once,
not once per probe) that runs the probes one at a time; a probe that has not answered
within its cap is a hang: the worker is killed (by its own pid) and the next probe starts
a fresh one. :func:`refusal_line`, :func:`infeasible_cause` and :func:`python_refusal`
hold the properties of the outcomes the tier accepts; anything else fails the probe.
"""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: The checkout under test (this file is ``<repo>/tests/hostile/hostile_runner.py``).
REPO_ROOT = Path(__file__).resolve().parents[2]
WORKER_SCRIPT = Path(__file__).resolve().with_name("hostile_worker.py")

#: Hang cap of one probe [s]: far above any accepted probe's run on a slow shared core (a
#: refusal takes milliseconds, the slowest solve of the table about two seconds), far below
#: what an unbounded request runs for. A cap, not a timing assertion.
HANG_CAP_S = 120.0


def child_env(**extra: str) -> dict[str, str]:
    """The environment of a child process: this checkout first on its path, a headless
    figure backend, and none of the user's limits (the defaults apply, as in a clean shell)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("TRAJOPT_")}
    paths = [str(REPO_ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]
    env.update(PYTHONPATH=os.pathsep.join(paths), MPLBACKEND="Agg", **extra)
    return env


@dataclass
class Outcome:
    """What one probe did: the worker's reply, or ``hang`` / ``crash``."""

    reply: dict[str, Any] = field(default_factory=dict)
    hang: bool = False
    crash: str | None = None

    @property
    def code(self) -> Any:
        return self.reply.get("code")

    @property
    def err(self) -> str:
        return self.reply.get("err", "")

    @property
    def out(self) -> str:
        return self.reply.get("out", "")

    def texts(self) -> str:
        """Everything the probe wrote, Python-level and from C."""
        r = self.reply
        return "".join(r.get(k, "") for k in ("out", "err", "fd_out", "fd_err"))

    def describe(self) -> str:
        if self.hang:
            return f"hang: no answer within {HANG_CAP_S:g} s"
        if self.crash is not None:
            return f"the worker died: {self.crash}"
        return json.dumps({k: v for k, v in self.reply.items() if k != "seconds"})[:2000]


class Worker:
    """One probe process at a time; :meth:`run` restarts it after a hang or a crash."""

    def __init__(self, cap_s: float = HANG_CAP_S) -> None:
        self.cap_s = cap_s
        self._proc: subprocess.Popen[str] | None = None
        self._replies: queue.Queue[str | None] = queue.Queue()
        self._log = tempfile.TemporaryFile(mode="w+")

    def _start(self) -> subprocess.Popen[str]:
        proc = subprocess.Popen(
            [sys.executable, str(WORKER_SCRIPT)], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, stderr=self._log, text=True, env=child_env(),
            cwd=tempfile.gettempdir(),
        )  # fmt: skip
        replies: queue.Queue[str | None] = queue.Queue()

        def read() -> None:
            assert proc.stdout is not None
            for line in proc.stdout:
                replies.put(line)
            replies.put(None)  # end of file: the worker is gone

        threading.Thread(target=read, daemon=True).start()
        self._proc, self._replies = proc, replies
        return proc

    def run(self, request: dict[str, Any], cwd: Path, cap_s: float | None = None) -> Outcome:
        """Run one request (``{"cli": argv}`` or ``{"python": source}``) in ``cwd``."""
        proc = self._proc if self._proc is not None and self._proc.poll() is None else None
        proc = proc or self._start()
        assert proc.stdin is not None
        proc.stdin.write(json.dumps({**request, "cwd": str(cwd)}) + "\n")
        proc.stdin.flush()
        try:
            line = self._replies.get(timeout=self.cap_s if cap_s is None else cap_s)
        except queue.Empty:
            self.close(kill=True)
            return Outcome(hang=True)
        if line is None:
            self._log.seek(0)
            crash = f"exit {proc.wait()}; stderr: {self._log.read()[-2000:]}"
            self._proc = None
            return Outcome(crash=crash)
        return Outcome(reply=json.loads(line))

    def cli(self, argv: list[str], cwd: Path, cap_s: float | None = None) -> Outcome:
        return self.run({"cli": list(argv)}, cwd, cap_s)

    def python(self, source: str, cwd: Path, cap_s: float | None = None) -> Outcome:
        return self.run({"python": source}, cwd, cap_s)

    def close(self, kill: bool = False) -> None:
        """End the worker this object started: EOF on its stdin, then a kill if it lingers
        (at once with ``kill``: it is busy with a hung probe)."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        if kill and proc.poll() is None:
            proc.kill()
        if proc.poll() is None:
            try:
                assert proc.stdin is not None
                proc.stdin.close()
                proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                proc.kill()
        proc.wait()


# ---------------------------------------------------------------------------- properties
def broken(o: Outcome) -> str | None:
    """Why the outcome is one no input may cause (a hang, a crash, a traceback), or None."""
    if o.hang or o.crash is not None or "escaped" in o.reply:
        return o.describe()
    if "Traceback" in o.texts():
        return "a traceback: " + o.describe()
    return None


def not_refused(o: Outcome) -> str | None:
    """Why the outcome is not a refusal of bad input (exit status 2, one line on stderr,
    ``trajopt: error: ...``), or None."""
    if (why := broken(o)) is not None:
        return why
    lines = o.err.strip().splitlines()
    if o.code != 2 or len(lines) != 1 or not lines[0].startswith("trajopt: error: "):
        return "not exit 2 with one line: " + o.describe()
    return None


#: How the CLI states each cause of an infeasible mission, one line each on stderr.
BECAUSE = "trajopt: infeasible because "


def not_infeasible(o: Outcome) -> str | None:
    """Why the outcome is not a mission found infeasible (exit 1, a status line
    ``infeasible`` on stdout, and on stderr at least one ``because`` line and nothing else),
    or None."""
    if (why := broken(o)) is not None:
        return why
    status = any(line.split()[:2] == ["status", "infeasible"] for line in o.out.splitlines())
    causes = o.err.strip().splitlines()
    because = bool(causes) and all(line.startswith(BECAUSE) for line in causes)
    if o.code != 1 or not (status and because):
        return "not exit 1 with an infeasible status and its cause: " + o.describe()
    return None


def refusal_line(o: Outcome) -> str:
    """The one line of a command refused as bad input."""
    why = not_refused(o)
    assert why is None, why
    return o.err.strip()


def infeasible_cause(o: Outcome) -> list[str]:
    """The causes (``because`` lines) of a mission found infeasible."""
    why = not_infeasible(o)
    assert why is None, why
    return [line.removeprefix(BECAUSE) for line in o.err.strip().splitlines()]


def solved(o: Outcome) -> str:
    """The summary of a command that succeeded: exit 0, no internal error, no traceback."""
    why = broken(o)
    assert why is None, why
    assert o.code == 0 and "internal error" not in o.err, o.describe()
    return o.out


def python_refusal(o: Outcome, error: str = "TrajoptError") -> str:
    """The message of a Python call refused with ``error`` (a subclass of it), on one line."""
    assert not o.hang and o.crash is None, o.describe()
    assert error in o.reply.get("raised", []), o.describe()
    message = o.reply["message"]
    assert "\n" not in message and "Traceback" not in message, o.describe()
    return message
