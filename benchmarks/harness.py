"""The timing and memory harness every benchmark uses.

One place for what each ``bench_*.py`` script needs besides its own cases, targets and
baselines:

* **timing**: :func:`timed` runs a function a few times untimed (warm-up), then
  ``repeat`` timed times with Python's garbage collector off during each sample (as
  :mod:`timeit` does; a collection runs before each sample, outside the timing), and
  returns a :class:`Measurement` (samples, median, min, max, the per-stage samples if
  the function reports stages, and the first result). :func:`sample` times one call,
  for benchmarks that interleave the code under test with its baseline;
  :func:`interleaved` times several variants of one call in rounds (every variant once
  a round, the order alternating), so that load on the machine hits them alike.
* **comparison**: :meth:`Measurement.ratio` and :class:`Comparison` (a measurement
  against a baseline measured in the same run), printed as ``0.036 x baseline (27.8x
  faster)``; :func:`paired_ratios`, the per-round ratios of two interleaved
  measurements (their median and spread).
* **peak memory**: :func:`run_function` and :func:`run_snippet` run a module function
  or a Python snippet in a fresh interpreter, so that the benchmark's own allocations
  do not count, and read the child's ``VmHWM`` (peak resident set, from
  ``/proc/self/status``; ``ru_maxrss`` off Linux) at the post-import mark and at its
  end: a :class:`ChildMemory`. On Linux ``VmHWM`` is the primary number: it belongs to
  the address space and starts afresh at ``exec``, whereas ``ru_maxrss`` survives
  ``exec`` and can carry the forking parent's high-water mark.
* **output**: formatting of times (ms, s), sizes (MiB, GiB) and ratios;
  :func:`common_parser`, the argparse parent of the options every benchmark shares
  (``--repeat``, ``--json PATH``, ``--quick``); :func:`write_json` and
  :func:`environment` (commit, versions, CPUs, load average).

The scripts are run as ``python benchmarks/bench_x.py``, so ``benchmarks/`` is on
``sys.path`` and they ``import harness``.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: ``benchmarks/`` and the repository root, located from this file.
BENCH_DIR = Path(__file__).resolve().parent
REPO_ROOT = BENCH_DIR.parent

MIB = 1024.0**2
GIB = 1024.0**3

# --------------------------------------------------------------------------- timing


@dataclass(frozen=True)
class Measurement:
    """Timing statistics of one thing measured, in seconds.

    Attributes
    ----------
    median, min, max : float
        Of the samples [s].
    repeat : int
        Number of samples.
    samples : tuple of float
        The samples [s]; empty for a derived measurement (see :meth:`__add__`).
    stages : dict of str to Measurement
        Per-stage measurements, when the timed function reported stages.
    result : object
        The first result of the timed function (warm-up's, else the first sample's);
        not part of the record's equality or JSON form.
    """

    median: float
    min: float
    max: float
    repeat: int
    samples: tuple[float, ...] = ()
    stages: Mapping[str, Measurement] = field(default_factory=dict)
    result: Any = field(default=None, repr=False, compare=False)

    @classmethod
    def of(
        cls,
        samples: Iterable[float],
        stages: Mapping[str, Measurement] | None = None,
        result: Any = None,
    ) -> Measurement:
        """The measurement of ``samples`` [s] (at least one)."""
        s = tuple(float(x) for x in samples)
        if not s:
            raise ValueError("a measurement needs at least one sample")
        return cls(statistics.median(s), min(s), max(s), len(s), s, dict(stages or {}), result)

    def ratio(self, baseline: Measurement | float) -> float:
        """``median / baseline`` (the baseline's median, or seconds)."""
        return self.median / _median_of(baseline)

    def scaled(self, factor: float) -> Measurement:
        """Every statistic and sample times ``factor`` (e.g. an extrapolation)."""
        return dataclasses.replace(
            self,
            median=self.median * factor,
            min=self.min * factor,
            max=self.max * factor,
            samples=tuple(x * factor for x in self.samples),
            stages={k: v.scaled(factor) for k, v in self.stages.items()},
        )

    def __add__(self, other: Measurement) -> Measurement:
        """Sum of the medians, of the minima and of the maxima (two parts of one run).

        A derived measurement: no samples, and the repeat count of ``self``.
        """
        return Measurement(
            self.median + other.median, self.min + other.min, self.max + other.max, self.repeat
        )

    def stats(self) -> dict[str, Any]:
        """JSON form: ``median_s``, ``min_s``, ``max_s``, ``repeat`` (and ``samples_s``)."""
        out: dict[str, Any] = {
            "median_s": self.median,
            "min_s": self.min,
            "max_s": self.max,
            "repeat": self.repeat,
        }
        if self.samples:
            out["samples_s"] = list(self.samples)
        return out


def _median_of(m: Measurement | float) -> float:
    return m.median if isinstance(m, Measurement) else float(m)


@dataclass(frozen=True)
class Comparison:
    """A measurement against a baseline measured in the same run, on the same inputs.

    Attributes
    ----------
    label : str
    subject, baseline : Measurement
    """

    label: str
    subject: Measurement
    baseline: Measurement

    @property
    def ratio(self) -> float:
        """``subject / baseline`` of the medians (below 1: the subject is faster)."""
        return self.subject.ratio(self.baseline)

    @property
    def speedup(self) -> float:
        """``baseline / subject`` of the medians."""
        return 1.0 / self.ratio

    def line(self) -> str:
        """``label: 0.036 x baseline (27.8x faster)``."""
        return f"{self.label}: {fmt_ratio(self.ratio)}"

    def stats(self) -> dict[str, Any]:
        """JSON form: the label, both measurements and the ratio."""
        return {
            "label": self.label,
            "subject": self.subject.stats(),
            "baseline": self.baseline.stats(),
            "ratio": self.ratio,
        }


def sample(fn: Callable[[], Any], gc_off: bool = True) -> tuple[float, Any]:
    """Time one call of ``fn``: ``(seconds, result)``.

    Parameters
    ----------
    fn
        The call to time.
    gc_off
        Collect, then keep Python's garbage collector off during the call (as
        :mod:`timeit` does), so that a collection triggered by earlier allocations does
        not land in the sample. Off for long runs that must not grow unboundedly.
    """
    if not gc_off:
        t0 = time.perf_counter()
        out = fn()
        return time.perf_counter() - t0, out
    gc.collect()
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        t0 = time.perf_counter()
        out = fn()
        elapsed = time.perf_counter() - t0
    finally:
        if was_enabled:
            gc.enable()
    return elapsed, out


def timed(
    fn: Callable[..., Any], repeat: int, warmup: int = 1, stages: bool = False
) -> Measurement:
    """Run ``fn`` ``warmup`` times untimed, then ``repeat`` timed samples.

    Parameters
    ----------
    fn
        The function; called as ``fn()``, or ``fn(stages_dict)`` with ``stages=True``,
        in which case it fills the dict with the time of each of its stages [s].
    repeat : int
        Timed samples (>= 1), each with the garbage collector off (see :func:`sample`).
    warmup : int
        Untimed runs first (first-call costs, caches); 0 for code with nothing to warm.
    stages : bool
        Whether ``fn`` reports stages.

    Returns
    -------
    Measurement
        Samples, median, min, max; per-stage measurements; the first result (each
        later result is dropped before the next run, as a caller would).
    """
    if repeat < 1:
        raise ValueError(f"repeat must be >= 1, got {repeat}")

    def call(st: dict[str, float]) -> Any:
        return fn(st) if stages else fn()

    result: Any = None
    have_result = False
    for _ in range(warmup):
        out = call({})
        if not have_result:
            result, have_result = out, True
        del out
    totals: list[float] = []
    per_stage: dict[str, list[float]] = {}
    for _ in range(repeat):
        st: dict[str, float] = {}
        elapsed, out = sample(lambda st=st: call(st))
        totals.append(elapsed)
        if not have_result:
            result, have_result = out, True
        del out
        for k, v in st.items():
            per_stage.setdefault(k, []).append(v)
    return Measurement.of(
        totals, {k: Measurement.of(v) for k, v in per_stage.items()}, result=result
    )


def interleaved(
    cases: Mapping[str, Callable[[], Any]], repeat: int, warmup: int = 1
) -> dict[str, Measurement]:
    """Time several variants of one call in ``repeat`` rounds, each variant once a round.

    The order alternates between rounds (forward, then reversed: A B, B A, ...), so that
    load on the machine and what one call leaves behind (caches, allocator state) hit
    every variant alike; each call is one :func:`sample` (GC off).

    Parameters
    ----------
    cases
        The variants by name, each called as ``fn()``.
    repeat : int
        Rounds (>= 1).
    warmup : int
        Untimed rounds first.

    Returns
    -------
    dict of str to Measurement
        By name; sample ``i`` of each is from round ``i`` (see :func:`paired_ratios`),
        ``result`` the first result.
    """
    if repeat < 1:
        raise ValueError(f"repeat must be >= 1, got {repeat}")
    names = list(cases)
    results: dict[str, Any] = {}
    samples: dict[str, list[float]] = {name: [] for name in names}
    for r in range(warmup + repeat):
        for name in names if r % 2 == 0 else names[::-1]:
            if r < warmup:
                out = cases[name]()
            else:
                elapsed, out = sample(cases[name])
                samples[name].append(elapsed)
            results.setdefault(name, out)
            del out
    return {name: Measurement.of(samples[name], result=results[name]) for name in names}


def paired_ratios(subject: Measurement, baseline: Measurement) -> Measurement:
    """The per-round ratios ``subject / baseline`` of two measurements taken in the same
    rounds (:func:`interleaved`, or any two lists of samples paired by index), as a
    :class:`Measurement` of dimensionless samples: median, min, max."""
    if len(subject.samples) != len(baseline.samples) or not subject.samples:
        raise ValueError("paired ratios need two non-empty sample lists of the same length")
    return Measurement.of(a / b for a, b in zip(subject.samples, baseline.samples, strict=True))


# --------------------------------------------------------------------------- memory

#: Run first in the child: the probe a snippet or a function records its marks with.
#: Kept to the standard library modules Python loads anyway (plus ``resource``), so the
#: post-import mark is that of the code measured.
_CHILD_PRELUDE = r"""
import json as _json, os as _os, resource as _resource, sys as _sys

class _Probe:
    "Memory marks of this process: post-import mark, peak, and extra numbers."

    def __init__(self):
        self.marks = {}
        self.extra = {}

    @staticmethod
    def status_bytes(key):
        try:
            with open("/proc/self/status") as f:
                for line in f:
                    if line.startswith(key + ":"):
                        return int(line.split()[1]) * 1024
        except OSError:
            pass
        return None

    def rss_bytes(self):
        "Resident set now (VmRSS) [bytes], or None off Linux."
        return self.status_bytes("VmRSS")

    def read(self):
        unit = 1 if _sys.platform == "darwin" else 1024
        return {"vmhwm": self.status_bytes("VmHWM"), "vmrss": self.status_bytes("VmRSS"),
                "maxrss": _resource.getrusage(_resource.RUSAGE_SELF).ru_maxrss * unit}

    def mark(self):
        "The post-import mark: call after imports and set-up, before the code measured."
        self.marks["mark"] = self.read()

    def peak(self):
        "Read the peak now (default: at the end), e.g. before tracemalloc work."
        self.marks["peak"] = self.read()

probe = _Probe()
probe.marks["start"] = probe.read()
"""

_CHILD_FUNCTION = r"""
import importlib.util as _ilu
_sys.path[:0] = {sys_path!r}
_spec = _ilu.spec_from_file_location({module!r}, {path!r})
_mod = _ilu.module_from_spec(_spec)
_sys.modules[{module!r}] = _mod
_spec.loader.exec_module(_mod)
probe.marks["import"] = probe.read()
_extra = getattr(_mod, {name!r})(probe, *_json.loads({args!r}))
if _extra:
    probe.extra.update(_extra)
"""

_CHILD_EPILOGUE = r"""
probe.marks.setdefault("peak", probe.read())
probe.marks.setdefault("mark", probe.marks.get("import", probe.marks["start"]))
print({marker!r} + _json.dumps({{"marks": probe.marks, "extra": probe.extra}}))
"""

_MARKER = "@@harness-memory@@ "


@dataclass(frozen=True)
class ChildMemory:
    """Peak memory of a child process.

    Attributes
    ----------
    peak_bytes : int
        Peak resident set at the child's end (or where it called ``probe.peak()``):
        ``VmHWM`` on Linux, else ``ru_maxrss``.
    mark_bytes : int
        The same at the post-import mark (``probe.mark()``; by default right after the
        module of a function was imported).
    source : str
        ``"vmhwm"`` or ``"maxrss"``: where the two numbers above come from.
    maxrss_peak_bytes, maxrss_mark_bytes : int
        The child's ``ru_maxrss`` at the same two points (absolute; may carry the
        forking parent's mark on Linux).
    rss_mark_bytes, rss_peak_bytes : int or None
        The resident set (``VmRSS``) at the same two points (None off Linux).
    children_maxrss_bytes : int
        The parent's ``RUSAGE_CHILDREN`` ``ru_maxrss`` after the child exited (the
        largest of every child so far).
    extra : dict
        Whatever the child put in ``probe.extra`` (or its function returned).
    """

    peak_bytes: int
    mark_bytes: int
    source: str
    maxrss_peak_bytes: int
    maxrss_mark_bytes: int
    rss_mark_bytes: int | None
    rss_peak_bytes: int | None
    children_maxrss_bytes: int
    extra: dict[str, Any]

    @property
    def increase_bytes(self) -> int:
        """``peak_bytes - mark_bytes``: what the measured code added."""
        return self.peak_bytes - self.mark_bytes


def maxrss_unit() -> int:
    """Bytes per unit of ``ru_maxrss``: kilobytes on Linux, bytes on macOS."""
    return 1 if sys.platform == "darwin" else 1024


def run_snippet(code: str, sys_path: Sequence[str | Path] = (REPO_ROOT,)) -> ChildMemory:
    """Run the Python ``code`` in a fresh interpreter and measure its peak memory.

    The snippet sees a ``probe``: it calls ``probe.mark()`` after its imports and
    set-up (the post-import mark; default: before the snippet), optionally
    ``probe.peak()`` (default: the peak is read at its end), and may put JSON-able
    numbers in ``probe.extra`` (``probe.rss_bytes()`` reads the resident set now).

    Parameters
    ----------
    code
        The snippet (run after ``sys_path`` is put in front of ``sys.path``).
    sys_path
        Directories to import from (default: the repository root).
    """
    head = f"_sys.path[:0] = {[str(p) for p in sys_path]!r}\n"
    return _run_child(head + code)


def run_function(path: str | Path, name: str, *args: Any) -> ChildMemory:
    """Import the file ``path`` in a fresh interpreter, call ``name(probe, *args)``.

    The module is imported under its file name (not ``__main__``), with ``benchmarks/``
    and the repository root on ``sys.path``; the post-import mark defaults to the end
    of that import. The function may call ``probe.mark()`` after its own set-up and
    ``probe.peak()`` (see :func:`run_snippet`), and return a dict of JSON-able numbers
    (merged into :attr:`ChildMemory.extra`).

    Parameters
    ----------
    path
        The module's file.
    name
        The function in it.
    *args
        JSON-able arguments.
    """
    path = Path(path).resolve()
    body = _CHILD_FUNCTION.format(
        sys_path=[str(BENCH_DIR), str(REPO_ROOT)],
        module=path.stem,
        path=str(path),
        name=name,
        args=json.dumps(list(args)),
    )
    return _run_child(body)


def _run_child(body: str) -> ChildMemory:
    code = _CHILD_PRELUDE + body + _CHILD_EPILOGUE.format(marker=_MARKER)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    lines = [x for x in proc.stdout.splitlines() if x.startswith(_MARKER)]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(
            f"memory child failed (exit {proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
        )
    rep = json.loads(lines[-1][len(_MARKER) :])
    mark, peak = rep["marks"]["mark"], rep["marks"]["peak"]
    source = "vmhwm" if peak["vmhwm"] is not None and mark["vmhwm"] is not None else "maxrss"
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * maxrss_unit()
    return ChildMemory(
        peak_bytes=peak[source],
        mark_bytes=mark[source],
        source=source,
        maxrss_peak_bytes=peak["maxrss"],
        maxrss_mark_bytes=mark["maxrss"],
        rss_mark_bytes=mark["vmrss"],
        rss_peak_bytes=peak["vmrss"],
        children_maxrss_bytes=children,
        extra=rep["extra"],
    )


# --------------------------------------------------------------------------- formatting


def fit_exponent(xs: list[float], ys: list[float]) -> float | None:
    """The least-squares slope of ``log y`` on ``log x`` (None below two points)."""
    if len(xs) < 2:
        return None
    lx, ly = [math.log(x) for x in xs], [math.log(y) for y in ys]
    mx, my = sum(lx) / len(lx), sum(ly) / len(ly)
    sxx = sum((a - mx) ** 2 for a in lx)
    return sum((a - mx) * (b - my) for a, b in zip(lx, ly, strict=True)) / sxx if sxx else None


def fmt_ms(seconds: float, width: int = 0, digits: int = 3) -> str:
    """``seconds`` in milliseconds: ``fmt_ms(0.0123, 8, 1)`` is ``'    12.3 ms'``."""
    return f"{seconds * 1e3:{width}.{digits}f} ms"


def fmt_time(seconds: float) -> str:
    """Three significant digits, in ms below one second, else in s: ``'2.23 ms'``."""
    return f"{seconds * 1e3:.3g} ms" if seconds < 1 else f"{seconds:.3g} s"


def fmt_mib(n_bytes: float, width: int = 0, digits: int = 1) -> str:
    """``n_bytes`` in MiB: ``'57.2 MiB'``."""
    return f"{n_bytes / MIB:{width}.{digits}f} MiB"


def fmt_gib(n_bytes: float, width: int = 0, digits: int = 3) -> str:
    """``n_bytes`` in GiB: ``'0.269 GiB'``."""
    return f"{n_bytes / GIB:{width}.{digits}f} GiB"


def fmt_ratio(ratio: float) -> str:
    """A ratio to a baseline: ``'0.036 x baseline (27.8x faster)'``.

    Three decimals, or three significant digits below 0.01 so small ratios keep them.
    """
    if not math.isfinite(ratio) or ratio <= 0:
        return f"{ratio} x baseline"
    num = f"{ratio:.3f}" if ratio >= 0.01 else f"{ratio:.3g}"
    word = f"{1 / ratio:.3g}x faster" if ratio <= 1 else f"{ratio:.3g}x slower"
    return f"{num} x baseline ({word})"


def fmt_stats(m: Measurement, fmt: Callable[[float], str] = fmt_time) -> str:
    """``median X  min Y  max Z  (n = k)``, each number through ``fmt``."""
    return f"median {fmt(m.median)}  min {fmt(m.min)}  max {fmt(m.max)}  (n = {m.repeat})"


def fmt_spread(ratios: Measurement) -> str:
    """Paired ratios: ``median 0.640 (IQR 0.610-0.668, range 0.55-0.74, n = 31)``."""
    q1, _, q3 = (
        statistics.quantiles(ratios.samples, n=4) if ratios.repeat > 1 else [ratios.median] * 3
    )
    return (
        f"median {ratios.median:.3f} (IQR {q1:.3f}-{q3:.3f}, range {ratios.min:.3f}-"
        f"{ratios.max:.3f}, n = {ratios.repeat})"
    )


# --------------------------------------------------------------------------- options, output


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def common_parser(
    repeat_help: str = "timed runs", repeat: bool = True, quick: bool = True
) -> argparse.ArgumentParser:
    """The argparse parent of the options every benchmark shares.

    ``--repeat N`` (default None: the benchmark's own), ``--json PATH`` (default None)
    and ``--quick``. Use as ``argparse.ArgumentParser(parents=[common_parser()])``.

    Parameters
    ----------
    repeat_help
        Help text of ``--repeat`` (say what is repeated and the default).
    repeat, quick
        Whether to offer ``--repeat`` and ``--quick`` (a benchmark that times single
        long runs has neither).
    """
    p = argparse.ArgumentParser(add_help=False)
    if repeat:
        p.add_argument("--repeat", type=positive_int, default=None, help=repeat_help)
    if quick:
        p.add_argument("--quick", action="store_true", help="fewer repeats, a short run")
    p.add_argument(
        "--json", type=Path, default=None, metavar="PATH", help="also write the numbers here"
    )
    return p


def _to_json(obj: Any) -> Any:
    if isinstance(obj, Measurement | Comparison):
        return obj.stats()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "tolist"):  # NumPy arrays and scalars
        return obj.tolist()
    return str(obj)


def write_json(path: Path | str | None, payload: Any) -> None:
    """Write ``payload`` to ``path`` as indented JSON (nothing if ``path`` is None).

    Measurements and comparisons are written as their :meth:`~Measurement.stats`,
    other dataclasses as dicts, NumPy values as lists or numbers, anything else that
    JSON lacks as its ``str``. The parent folder is created.
    """
    if path is None:
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2, default=_to_json) + "\n", encoding="utf-8")
    print(f"wrote {path}")


def git_commit() -> str | None:
    """The repository's ``HEAD`` commit, or None."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=BENCH_DIR, capture_output=True, text=True, check=True
        )
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip()


def environment() -> dict[str, Any]:
    """Commit, Python and NumPy versions, CPU count and load average, for the JSON."""
    try:
        import numpy as np

        numpy_version: str | None = np.__version__
    except ImportError:
        numpy_version = None
    return {
        "commit": git_commit(),
        "python": platform.python_version(),
        "numpy": numpy_version,
        "cpu_count": os.cpu_count(),
        "loadavg": os.getloadavg(),
    }


def environment_line() -> str:
    """One line: trajopt, NumPy and Python versions, CPUs, load average."""
    import numpy as np

    import trajopt

    return (
        f"trajopt {trajopt.__version__}, numpy {np.__version__}, Python "
        f"{platform.python_version()}, {os.cpu_count()} CPUs, load average "
        f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
