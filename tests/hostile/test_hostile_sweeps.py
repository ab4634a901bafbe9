"""A sweep interrupted, killed and tampered with resumes to the table of a clean run.

``trajopt reproduce --studies bezier --quick --workers 1`` runs in its own process group
four times: a clean run; one interrupted by a real SIGINT after its third result (exit 130,
its one line naming the cache); one resuming it, killed with SIGKILL of the whole group
(driver and cluster) after three more; and, with one cached entry edited in between, one
that resumes to the end. The last must compute exactly the rows not cached and the edited
one, say so, and write the clean run's ``runs.csv`` (the columns that time the runs aside);
no run may leave a process behind. The signals come from the driver's own result callback
(``on_result``), so where they land is deterministic, not a matter of timing.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hostile_runner import HANG_CAP_S, child_env

from trajopt.studies.engine import TIMING_COLUMNS

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(os.name != "posix", reason="process groups and SIGKILL are POSIX"),
]

SWEEP = ["reproduce", "--studies", "bezier", "--quick", "--workers", "1"]
RUNS = 11  # the bezier study's runs in --quick

#: The command line, with a SIGINT (``int``) or a SIGKILL of the process group (``kill``)
#: sent from the driver's result callback after its ``after``-th result of this run.
_DRIVER = """
import os, signal, sys
from trajopt.cli import main
from trajopt.studies import report

if __name__ == "__main__":
    after, how, argv = int(sys.argv[1]), sys.argv[2], sys.argv[3:]
    run = report.run_studies

    def stop(n, row):
        if n == after:
            if how == "kill":
                os.killpg(0, signal.SIGKILL)  # kill -9 of the driver and its cluster at once
            os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C

    def run_then_stop(*args, **kwargs):
        return run(*args, on_result=stop, **kwargs)

    report.run_studies = run_then_stop
    sys.exit(main(argv))
"""


def _group_gone(pgid: int, grace_s: float = 30.0) -> bool:
    """Whether every process of the group has exited (within a grace period)."""
    deadline = time.monotonic() + grace_s
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.2)
    return False


def _run(cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    """One process group of ours: run it, and leave none of its processes behind."""
    proc = subprocess.Popen(
        [sys.executable, *args], cwd=cwd, env=child_env(), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        out, err = proc.communicate(timeout=HANG_CAP_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail(f"{args}: no end within {HANG_CAP_S:g} s")
    lingered = not _group_gone(proc.pid)
    if lingered:
        os.killpg(proc.pid, signal.SIGKILL)
    assert not lingered, f"{args}: processes of the run outlived it"
    assert "Traceback" not in out + err, err
    return subprocess.CompletedProcess(args, proc.returncode, out, err)


def _cli(cwd: Path, out: str) -> subprocess.CompletedProcess[str]:
    return _run(cwd, "-m", "trajopt.cli", *SWEEP, "--out", out)


def _stopped(cwd: Path, out: str, after: int, how: str) -> subprocess.CompletedProcess[str]:
    return _run(cwd, str(cwd / "driver.py"), str(after), how, *SWEEP, "--out", out)


def _table(path: Path) -> list[dict[str, str]]:
    with (path / "runs.csv").open() as fh:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(fh)]


def _cached(path: Path) -> set[str]:
    return {p.stem for p in (path / "cache").glob("*.json")}


def test_an_interrupted_killed_and_tampered_sweep_resumes_to_the_clean_table(
    tmp_path: Path,
) -> None:
    (tmp_path / "driver.py").write_text(_DRIVER)
    clean = _cli(tmp_path, "clean")
    assert clean.returncode == 0, clean.stderr
    assert f"{RUNS} runs ({RUNS} distinct): 0 cached, {RUNS} computed" in clean.stdout

    # Ctrl-C after the third result: exit 130, one line saying where the finished runs are
    stopped = _stopped(tmp_path, "sweep", 3, "int")
    assert stopped.returncode == 130, stopped.stderr
    errors = [x for x in stopped.stderr.splitlines() if x.startswith("trajopt:")]
    assert errors == [
        "trajopt: interrupted; finished runs are cached in sweep/cache: run the same command "
        "again to resume"
    ], stopped.stderr
    first = _cached(tmp_path / "sweep")
    assert len(first) >= 3 and not (tmp_path / "sweep" / "runs.csv").exists()

    # kill -9 of the resumed sweep's whole group after three more results
    killed = _stopped(tmp_path, "sweep", 3, "kill")
    assert killed.returncode == -signal.SIGKILL
    done = _cached(tmp_path / "sweep")
    assert first < done and len(done) >= len(first) + 3

    # an entry edited on disk (its row, not its checksum) must be recomputed, not used
    edited = sorted(done)[0]
    entry = tmp_path / "sweep" / "cache" / f"{edited}.json"
    data = json.loads(entry.read_text())
    data["row"]["objective"] = float(data["row"]["objective"]) + 1.0
    entry.write_text(json.dumps(data))

    resumed = _cli(tmp_path, "sweep")
    assert resumed.returncode == 0, resumed.stderr
    summary = resumed.stdout.splitlines()[0]
    cached, computed = len(done) - 1, RUNS - len(done) + 1
    assert summary.startswith(f"{RUNS} runs ({RUNS} distinct): {cached} cached, {computed} "
                              "computed"), summary  # fmt: skip
    assert summary.endswith("; 1 cache entries failed verification and were recomputed"), summary
    assert _table(tmp_path / "sweep") == _table(tmp_path / "clean")
