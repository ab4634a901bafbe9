"""What every CasADi ``nlpsol`` backend shares: its description, its cached instance per
programme, and one solve that returns a raw outcome and never raises.

A *programme* is any object with ``nlp_cached`` (CasADi's ``{"x", "p", "f", "g"}``),
``derivatives`` (named CasADi functions a backend may take instead of its own), ``lock``
(held while one of its solvers runs) and, for stage-structured solvers, ``equality``; one
with ``solver_programme`` (a programme of many networks bound to one) has its solvers
built on and cached by that one.
Backends (:mod:`trajopt.solvers.ipopt`, :mod:`~trajopt.solvers.sqpmethod`,
:mod:`~trajopt.solvers.fatrop`) each hold their options and their own status map.
"""

from __future__ import annotations

import contextlib
import io
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import checked_options
from trajopt.status import Status
from trajopt.util.caches import cached
from trajopt.util.limits import Range, check_option_ranges

__all__ = ["QUIET", "NLPOutcome", "NLPSolver", "check_solver_options", "nlp_solver", "solve_nlp"]

#: CasADi options of every backend: no timing printout, no parametric sensitivities.
QUIET: dict[str, Any] = {"print_time": False, "calc_lam_p": False}


@dataclass(frozen=True, eq=False)
class NLPSolver:
    """One CasADi ``nlpsol`` plugin.

    Attributes
    ----------
    name : str
        Registry key.
    plugin : str
        CasADi plugin name.
    options : callable
        ``(mode, max_iter, tol, verbose) -> dict`` of ``nlpsol`` options, ``mode`` one of
        ``"cold"`` (the solver's defaults), ``"first"`` (a primal-only warm start),
        ``"warm"`` (a primal-dual warm-started stage).
    status : callable
        ``stats -> (Status, raw status string)``, through the backend's status map.
    dual_warm_start : bool
        Whether ``lam_x0`` / ``lam_g0`` are passed on between stages.
    description : str
    derivatives : mapping
        ``nlpsol`` option name -> key of the programme's ``derivatives`` to pass under it
        (when the programme has it; otherwise CasADi differentiates).
    transcriptions : tuple of str
        The transcriptions it can run (fatrop needs a stage-wise structure).
    structure_options : callable or None
        ``programme -> dict`` of options that depend on it (fatrop's ``equality``).
    option_ranges : mapping
        ``solver_options`` name -> the :class:`~trajopt.util.limits.Range` the backend
        documents for it, checked (with a message naming the range) before the probe.

    Compared and hashed by identity: the backends are module-level singletons, and the
    cache of built solvers is keyed on them.
    """

    name: str
    plugin: str
    options: Callable[[str, int, float, bool], dict[str, Any]]
    status: Callable[[dict[str, Any]], tuple[Status, str]]
    dual_warm_start: bool
    description: str
    derivatives: Mapping[str, str] = field(default_factory=dict)
    transcriptions: tuple[str, ...] = ("direct", "shooting")
    structure_options: Callable[[Any], dict[str, Any]] | None = None
    option_ranges: Mapping[str, Range] = field(default_factory=dict)

    def available(self) -> bool:
        """Whether CasADi here has the plugin."""
        import casadi as ca

        return bool(ca.has_nlpsol(self.plugin))


#: CasADi's error lines read ".../file.cpp:LINE: message".
_SOURCE_PREFIX = re.compile(r"^.*?\.[ch]pp:\d+:\s*")


def _probe(plugin: str, options: Mapping[str, Any]) -> str | None:
    """Why ``nlpsol`` refuses ``options`` on a one-variable NLP (None: it takes them)."""
    import casadi as ca

    x = ca.MX.sym("x")
    try:
        # IPOPT prints its option errors, through CasADi, to sys.stdout
        with contextlib.redirect_stdout(io.StringIO()):
            ca.nlpsol("probe", plugin, {"x": x, "f": x * x}, dict(options))
    except RuntimeError as exc:
        lines = [_SOURCE_PREFIX.sub("", ln).strip() for ln in str(exc).splitlines()]
        lines = [ln for ln in lines if ln]
        words = ("option", "illegal", "invalid", "mismatch")
        about = [ln for ln in lines if any(w in ln.lower() for w in words)] or lines[-1:]
        return about[0] if about else "refused"
    return None


@cached(8, "one per plugin: three NLP backends")
def _probes(plugin: str) -> bool:
    """Whether ``plugin`` builds the probe's one-variable NLP at all (fatrop-like backends
    that need a stage structure may not)."""
    return _probe(plugin, {}) is None


def check_solver_options(spec: NLPSolver, options: Any) -> dict[str, Any]:
    """``solver_options`` as a dict, or a one-line :class:`~trajopt.errors.TrajoptError`:
    not a mapping of option names, or options ``spec``'s ``nlpsol`` does not take (an
    unknown name, a wrong type, a value out of range), found before anything is built.
    CasADi raises those when a solver is constructed, which a solve would report as a
    failed stage.

    The options in ``spec.option_ranges`` are first checked against the range the backend
    documents (a bool, a string or NaN refused; the message names the range), then every
    option is probed on a one-variable NLP; a backend that cannot build that one is not
    probed.
    """
    opts = checked_options(options, spec.name, lambda opts: None)
    opts = check_option_ranges(opts, spec.option_ranges, spec.name)
    return checked_options(
        opts, spec.name, lambda opts: _probe(spec.plugin, opts) if _probes(spec.plugin) else None
    )


def _freeze(options: Mapping[str, Any] | None) -> tuple[tuple[str, Any], ...]:
    return tuple(sorted((options or {}).items()))


def nlp_solver(
    programme: Any,
    spec: NLPSolver,
    mode: str,
    max_iter: int,
    tol: float,
    verbose: bool = False,
    extra: tuple[tuple[str, Any], ...] = (),
) -> Any:
    """The cached ``nlpsol`` of ``programme`` for one backend, mode, limits and options.

    Built once per structure (``programme.solver_programme`` when it has one: every
    network of a shape shares it) and reused across warm starts, stages, calls and
    networks; only the parameters ``p``, the start and the bounds change between solves.
    """
    shared = getattr(programme, "solver_programme", programme)
    return _nlp_solver(shared, spec, mode, max_iter, tol, verbose, extra)


@cached(64, "3 start modes x the programmes in use, shared per shape (about ten a sweep)")
def _nlp_solver(
    programme: Any,
    spec: NLPSolver,
    mode: str,
    max_iter: int,
    tol: float,
    verbose: bool,
    extra: tuple[tuple[str, Any], ...],
) -> Any:
    import casadi as ca

    opts = {**spec.options(mode, max_iter, tol, verbose)}
    if spec.structure_options is not None:
        opts.update(spec.structure_options(programme))
    derivatives = getattr(programme, "derivatives", {})
    opts.update(
        {opt: derivatives[key] for opt, key in spec.derivatives.items() if key in derivatives}
    )
    opts.update(dict(extra))
    return ca.nlpsol(f"{spec.name}_{mode}", spec.plugin, programme.nlp_cached, opts)


@dataclass(frozen=True, eq=False)
class NLPOutcome:
    """What one solve returned, before any interpretation by a method.

    Attributes
    ----------
    status : Status
    raw_status : str
    iterations : int
    time : float [s]
    x, lam_x, lam_g, g : ndarray or None
        Primal point, multipliers and constraint values (None when the backend raised).
    stats : dict
        The backend's own statistics (CasADi's ``stats()``), trimmed to plain values,
        and ``codegen``: the programme's ``codegen`` status when it has one.
    """

    status: Status
    raw_status: str
    iterations: int
    time: float
    x: NDArray[np.float64] | None = None
    lam_x: NDArray[np.float64] | None = None
    lam_g: NDArray[np.float64] | None = None
    g: NDArray[np.float64] | None = None
    stats: dict[str, Any] = field(default_factory=dict)


def solve_nlp(
    programme: Any,
    spec: NLPSolver,
    *,
    x0: NDArray[np.float64],
    p: NDArray[np.float64],
    bounds: Mapping[str, NDArray[np.float64]],
    mode: str = "cold",
    max_iter: int = 100,
    tol: float = 1e-6,
    lam_x0: NDArray[np.float64] | None = None,
    lam_g0: NDArray[np.float64] | None = None,
    verbose: bool = False,
    options: Mapping[str, Any] | None = None,
) -> NLPOutcome:
    """Solve ``programme`` once with backend ``spec``; a failure is a status, never raised.

    ``x0`` is clipped into the bounds; duals are passed on only to backends that take them.
    ``options`` are backend options passed through as given (e.g. ``{"ipopt.linear_solver":
    "ma27"}``), ``verbose`` turns the backend's own log on.
    """
    t0 = time.perf_counter()
    with _ctrl_c_survives_casadi():  # a Ctrl-C CasADi catches still stops the caller
        try:
            sol_fn = nlp_solver(
                programme, spec, mode, int(max_iter), float(tol), bool(verbose), _freeze(options)
            )
            args: dict[str, Any] = {
                "x0": np.clip(x0, bounds["lbx"], bounds["ubx"]),
                "p": p,
                **{k: bounds[k] for k in ("lbx", "ubx", "lbg", "ubg")},
            }
            if spec.dual_warm_start and lam_x0 is not None and lam_g0 is not None:
                args["lam_x0"], args["lam_g0"] = lam_x0, lam_g0
            with programme.lock:
                out = sol_fn(**args)
                stats = dict(sol_fn.stats())
        except Exception as exc:  # a failing backend reports, it never crashes the caller
            return NLPOutcome(
                Status.SOLVER_ERROR, f"{type(exc).__name__}: {exc}", 0, time.perf_counter() - t0
            )
    status, raw = spec.status(stats)
    iterations = int(stats.get("iter_count", 0))
    if status is Status.SOLVER_ERROR and iterations >= max_iter:
        status = Status.USER_LIMIT  # a backend that reports its iteration limit vaguely
    return NLPOutcome(
        status=status,
        raw_status=raw,
        iterations=iterations,
        time=time.perf_counter() - t0,
        x=np.asarray(out["x"], dtype=float).ravel(),
        lam_x=np.asarray(out["lam_x"], dtype=float).ravel(),
        lam_g=np.asarray(out["lam_g"], dtype=float).ravel(),
        g=np.asarray(out["g"], dtype=float).ravel(),
        stats={
            "t_wall_total": stats.get("t_wall_total"),
            "iterations": _iterations(stats),
            # how the programme's functions ran: "off" (CasADi's virtual machine) or the
            # status of their compiled code, a fallback included (see formulations.codegen)
            "codegen": getattr(programme, "codegen", None),
        },
    )


@contextlib.contextmanager
def _ctrl_c_survives_casadi() -> Iterator[None]:
    """Let a Ctrl-C during the solve reach the caller as :class:`KeyboardInterrupt`.

    CasADi turns an exception raised inside a solve (Python's default SIGINT handler runs
    when CasADi checks for signals) into a failed status and returns, so an interrupted
    continuation would go on with its next stage. While the solve runs (main thread, the
    default handler in place), a handler records the interrupt; it is raised on return.
    """
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGINT) is not signal.default_int_handler
    ):
        yield
        return
    hit: list[bool] = []

    def record(signum: int, frame: Any) -> None:
        hit.append(True)
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, record)
    stderr, sys.stderr = sys.stderr, _WithoutCasadiInterruptWarning(sys.stderr, hit)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        sys.stderr.flush()
        sys.stderr = stderr
    if hit:
        raise KeyboardInterrupt


class _WithoutCasadiInterruptWarning:
    """``sys.stderr`` less CasADi's own warning about the interrupt it caught (once ``hit``
    is set): the caller reports the interrupt in its own words. After an interrupt, text is
    held line by line (CasADi writes a line in pieces) and every other line passes on."""

    def __init__(self, stream: Any, hit: list[bool]) -> None:
        self._stream, self._hit, self._line = stream, hit, ""

    def write(self, text: str) -> int:
        if not self._hit:
            return self._stream.write(text)
        self._line += text
        *lines, self._line = self._line.split("\n")
        for line in lines:
            if not (line.startswith("CasADi - ") and "WARNING(" in line):
                self._stream.write(line + "\n")
        return len(text)

    def flush(self) -> None:
        if self._line and not self._line.startswith("CasADi - "):
            self._stream.write(self._line)
            self._line = ""
        self._stream.flush()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def _iterations(stats: Mapping[str, Any]) -> dict[str, list[float]] | None:
    """IPOPT's per-iteration record (objective, primal and dual infeasibility), if any."""
    it = stats.get("iterations")
    if not isinstance(it, Mapping):
        return None
    keep = {k: [float(v) for v in it[k]] for k in ("obj", "inf_pr", "inf_du") if k in it}
    return keep or None
