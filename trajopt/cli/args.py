"""What the ``trajopt`` command line accepts: the types of its arguments, the tables of its
scenario and method flags, and the checks it makes of option values and output paths before
the first solve. Each refusal is a :class:`CLIError` or :class:`argparse.ArgumentTypeError`
naming the user's flag or file (exit 2 from :func:`trajopt.cli.main`)."""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import types
import typing
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from trajopt.errors import TrajoptError, did_you_mean
from trajopt.methods import METHODS
from trajopt.model.antenna import ANTENNAS
from trajopt.model.backhaul import AF_FORMS, SHARE_RULES
from trajopt.model.links import BACKHAUL_LINKS, UAV_LINKS
from trajopt.model.scenario import _check_pairs
from trajopt.util.io import JSONInputError, loads_json, read_json
from trajopt.util.limits import check_options


class CLIError(Exception):
    """A usage error, reported on one line."""


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line, with no usage dump, and which names
    the closest valid flag of an unknown one (``--methd``: did you mean ``--method``?)."""

    def error(self, message: str) -> NoReturn:
        raise CLIError(message)

    def parse_args(self, args: Any = None, namespace: Any = None) -> Any:  # type: ignore[override]
        parsed, extras = self.parse_known_args(args, namespace)
        if extras:
            unknown = [a.partition("=")[0] for a in extras if a.startswith("-")]
            self.error(
                f"unrecognized arguments: {' '.join(extras)}"
                + did_you_mean(unknown, self._flags(parsed))
            )
        return parsed

    def _flags(self, parsed: argparse.Namespace) -> list[str]:
        """The long flags of this parser and of the command ``parsed`` chose."""
        parsers: list[argparse.ArgumentParser] = [self]
        for action in self._actions:
            if isinstance(action, argparse._SubParsersAction):
                chosen = action.choices.get(getattr(parsed, action.dest, None))
                if chosen is not None:
                    parsers.append(chosen)
        return [
            flag
            for parser in parsers
            for action in parser._actions
            for flag in action.option_strings
            if flag.startswith("--")
        ]


def _number(name: str, *, positive: bool = False) -> Any:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number; got {text!r}") from None
        if positive and not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"must be a positive finite number; got {text!r}")
        return value

    parse.__name__ = name
    return parse


def _whole(name: str, minimum: int) -> Any:
    """An argparse type: a whole number at least ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = minimum - 1
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be a whole number >= {minimum}; got {text!r}")
        return value

    parse.__name__ = name
    return parse


def _count(name: str) -> Any:
    return _whole(name, 1)


_seed = _whole("--seed", 0)


def _key_value(text: str, flag: str) -> tuple[str, Any]:
    """``KEY=VALUE`` of ``flag``, the value read as JSON, or as a string if it is a bare word."""
    key, sep, raw = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"{flag} takes KEY=VALUE; got {text!r}")
    try:
        value = loads_json(raw, f"{flag} {key}")
    except JSONInputError as exc:
        if "not valid JSON" not in str(exc):
            raise argparse.ArgumentTypeError(str(exc)) from None
        value = raw  # a bare word is a string
    return key, value


def _option(text: str) -> tuple[str, Any]:
    """``--set KEY=VALUE``: a method option, ``max-iter`` spelt as ``max_iter``."""
    key, value = _key_value(text, "--set")
    return key.replace("-", "_"), value


def _solver_option(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` for the backend, the key as given (``ipopt.linear_solver=ma27``)."""
    return _key_value(text, "--solver-option")


_SCENARIO_FLAGS: tuple[tuple[str, str, Any, str], ...] = (
    ("--uav-link", "uav_link", UAV_LINKS, "UAV -> UE path-loss model (hata)"),
    ("--antenna", "antenna", ANTENNAS, "antennas of the UAV and the MBSs (omni)"),
    ("--backhaul", "backhaul", None, "the UAV is a two-hop AF relay of its MBS"),
    ("--backhaul-model", "backhaul_model", BACKHAUL_LINKS, "MBS -> UAV model (uma)"),
    ("--af", "af", AF_FORMS, "end-to-end SIR of the AF relay (paper)"),
    ("--relay-share", "relay_share", SHARE_RULES, "share of relayed UEs (default)"),
    ("--shadowing-seed", "shadowing_seed", _seed, "seeded log-normal shadowing on MBS -> UAV"),
)


_NONE = object()  # "--warm-start none": pass None to the method


def _waypoint_list(value: Any, source: str) -> list[list[float]]:
    """``value`` as a list of ``[x, y]`` floats, or ``TrajoptError`` naming ``source``."""
    _check_pairs(source, value)
    arr = np.array(value, dtype=float)
    if arr.ndim != 2 or arr.shape[0] < 2 or not np.all(np.isfinite(arr)):
        raise TrajoptError(f"{source} must be at least two [x, y] waypoints of finite numbers")
    return arr.tolist()


def _warm_start(text: str) -> Any:
    """``dp``, ``line``, ``none``, or a JSON file of waypoints (a list, or a result's: then
    its path, which the method reads as a timed start)."""
    if text in ("dp", "line", "ipopt"):
        return text
    if text == "none":
        return _NONE
    if not Path(text).exists():
        raise argparse.ArgumentTypeError(
            f"must be dp, line, none or a JSON file of waypoints; no file {text!r}"
        )
    try:
        data = read_json(text, "waypoints file")
        waypoints = data.get("waypoints") if isinstance(data, dict) else data
        if not isinstance(waypoints, list):
            raise TrajoptError(f"{text!r} holds no list of [x, y] waypoints")
        listed = _waypoint_list(waypoints, f"{text}: waypoints")
        # a result's file is timed (saved, with samples, or waypoints at their T): the
        # method reads it in time; bare waypoints come as floats
        timed = isinstance(data, dict) and any(k in data for k in ("format", "samples", "T"))
        return text if timed else listed
    except TrajoptError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


_warm_start.__name__ = "--warm-start"


def _json_value(name: str) -> Any:
    def parse(text: str) -> Any:
        try:
            return loads_json(text, "the value")
        except JSONInputError as exc:
            raise argparse.ArgumentTypeError(f"{exc}; got {text!r}") from None

    parse.__name__ = name
    return parse


def _seconds(name: str) -> Any:
    """An argparse type: seconds > 0, or ``inf`` for no limit."""

    def parse(text: str) -> float:
        if text.strip().lower() == "inf":
            return math.inf
        try:
            return float(_number(name, positive=True)(text))
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(
                f"must be a positive number of seconds or inf; got {text!r}"
            ) from None

    parse.__name__ = name
    return parse


_time_limit = _seconds("--time-limit")


def _floats(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = []
    if not values or not all(math.isfinite(v) and v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"must be comma-separated positive numbers; got {text!r}")
    return values


#: Method options on the command line: (flag, option, type or None for a switch, help).
#: A method that does not take an option refuses it with a message listing its own.
_METHOD_FLAGS: tuple[tuple[str, str, Any, str], ...] = (
    ("--warm-start", "warm_start", _warm_start,
     "start of the NLP: dp, line or a waypoints JSON file; of the MIP: dp or none; "
     "of the OCP: dp, ipopt, line or a waypoints JSON file"),
    ("--solver", "solver", str,
     "backend: ipopt|sqpmethod|fatrop (ipopt), HIGHS|... (mip), CLARABEL|SCS|... (sca)"),
    ("--kinematic", "kinematic", None,
     "NLP: bound the waypoints' per-step acceleration and turn (not the limits as flown)"),
    ("--verbose", "verbose", None, "show the solver's own log (IPOPT's iteration table...)"),
    ("--max-iter", "max_iter", _count("--max-iter"), "NLP: iteration limit per stage"),
    ("--betas", "betas", _floats, "NLP: continuation schedule, e.g. 0.5,2,8"),
    ("--vehicle", "vehicle", str, "OCP: double-integrator (default) or unicycle"),
    ("--transcription", "transcription", str,
     "NLP: direct|shooting; OCP: multiple-shooting (default)|trapezoidal|hermite-simpson"),
    ("--h", "h", _number("--h", positive=True),
     "OCP: control step [s] (2; T / ceil(T / h) when it does not divide T)"),
    ("--end-at-rest", "end_at_rest", None, "OCP: at rest at both ends (free by default)"),
    ("--time-limit", "time_limit", _time_limit,
     "MIP: seconds for the whole solve, inf for none (300; 120 with --longterm)"),
    ("--min-rate", "min_rate", _json_value("--min-rate"),
     'MIP: minimum time-averaged rates, JSON {"UE index": bps/Hz}'),
    ("--no-fly", "no_fly", _json_value("--no-fly"), "MIP: no-fly nodes, JSON [[x, y], ...]"),
    ("--max-path-length", "max_path_length", _number("--max-path-length", positive=True),
     "MIP: path length budget [m]"),
    ("--max-hover-steps", "max_hover_steps", _seed, "MIP: at most this many hover steps"),
    ("--longterm", "longterm", str, "MIP: long-term objective (pf_longterm)"),
    ("--n-tangents", "n_tangents", _count("--n-tangents"), "MIP: tangents of the log (24)"),
    ("--model", "model", str, "SCA: objective model, first (linear) or second (second)"),
    ("--formulation", "formulation", str, "SCA: waypoints (waypoints) or ocp"),
    ("--acceptance", "acceptance", str,
     "SCA: exact (ratio test and the exact objective never falls) or smoothed (ratio only)"),
)  # fmt: skip


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _inside_cwd(path: Path) -> bool:
    """Whether ``path`` lies in the current directory's tree (symbolic links resolved)."""
    try:
        return path.resolve().is_relative_to(Path.cwd().resolve())
    except OSError:  # the current directory is gone, or a link loops
        return False


def _check_folder_writable(
    folder: Path, flag: str, given: str, *, mkdir: bool = False, named: bool = False
) -> None:
    """Refuse ``folder`` unless a file can be created in it (the folder is created if missing).

    Missing folders are created inside the current directory's tree; outside it only with
    ``mkdir`` (``--mkdir``), except ``folder`` itself when it is the output folder the user
    ``named`` and its parent exists: a mistyped absolute path must not leave new folders
    behind. Probed by creating (and removing) a file, since permissions alone do not tell
    (root ignores them; a read-only or virtual file system refuses anyway).
    """
    base = _nearest_existing(folder)
    if not base.is_dir():
        raise CLIError(f"{flag} {given}: {base} is a file, not a folder")
    target = folder.absolute()
    missing = [p for p in (target, *target.parents) if p != base and base in p.parents]
    if missing and not mkdir and not _inside_cwd(target):
        if not (named and missing == [target]):
            raise CLIError(
                f"{flag} {given}: the folder {missing[-1]} does not exist; pass --mkdir to "
                "create the missing folders outside the current directory"
            )
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder, prefix=".trajopt-probe."):
            pass
    except OSError as exc:
        raise CLIError(
            f"{flag} {given}: cannot write in {folder} ({exc.strerror or exc})"
        ) from None


def _check_out_file(given: str, flag: str = "--out", *, mkdir: bool = False) -> None:
    """Refuse an output file path that is a folder or sits where nothing can be written
    (or in missing folders outside the current directory, without ``mkdir``)."""
    path = Path(given)
    if path.is_dir() or given.endswith(("/", os.sep)):
        raise CLIError(f"{flag} {given} is a folder: give the path of a file to write")
    _check_folder_writable(path.parent, flag, given, mkdir=mkdir)


def _check_out_dir(given: str, flag: str = "--out", *, mkdir: bool = False) -> None:
    """Refuse an output folder path that is a file or cannot be created or written."""
    path = Path(given)
    if path.exists() and not path.is_dir():
        raise CLIError(f"{flag} {given} is a file: give a folder (it is created if missing)")
    _check_folder_writable(path, flag, given, mkdir=mkdir, named=True)


def _names(text: str, flag: str, what: str) -> list[str]:
    """A comma-separated list of names of ``what`` (``--methods``, ``--studies``): at least
    one, each once."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise CLIError(f"{flag} names no {what}; got {text!r}")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise CLIError(f"{flag} names {', '.join(twice)} more than once; give each once")
    return names


def _fits(value: Any, hint: Any) -> bool | None:
    """Whether ``value`` fits the annotation ``hint``: True, False, or None (cannot tell)."""
    if hint is Any:
        return None
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        verdicts = [_fits(value, h) for h in typing.get_args(hint)]
        if any(v is True for v in verdicts):
            return True
        return None if any(v is None for v in verdicts) else False
    return None


def _describe(hint: Any) -> str:
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return " or ".join(_describe(h) for h in typing.get_args(hint))
    names = {type(None): "null", bool: "true or false", int: "a whole number",
             float: "a number", str: "a string"}  # fmt: skip
    return names.get(hint, getattr(hint, "__name__", str(hint)))


def _shown(value: Any, hint: Any) -> str:
    """``value`` as the refusal names it: a string as a string (``--set max_iter='"50"'``
    gives the JSON string ``"50"``, which looks like a number when shown as ``'50'``), with
    what to give instead when its text, read as JSON, fits ``hint``."""
    if not isinstance(value, str):
        return repr(value)
    try:
        unquoted = loads_json(value, "the value")
    except JSONInputError:
        return f"the string {value!r}"
    if isinstance(unquoted, str) or _fits(unquoted, hint) is not True:
        return f"the string {value!r}"
    return f"the string {value!r}; give {value} (no quotes)"


def _check_option_values(method: str, options: dict[str, Any], given: dict[str, str]) -> None:
    """Refuse a method option whose value the method's signature does not admit.

    Checked here, before solving, because a value of the wrong type would otherwise
    reach the backend and come back as a solver failure (exit 1) instead of bad input.
    Options the method does not take are left to :func:`trajopt.solve` (it lists them).
    """
    run = getattr(METHODS.get(method), "run", None)
    try:
        hints = typing.get_type_hints(run) if run is not None else {}
    except Exception:  # an annotation this module cannot resolve: leave it to the method
        hints = {}
    for key, value in options.items():
        if key == "warm_start" and isinstance(value, list):
            options[key] = _waypoint_list(value, given.get(key, key))
            continue
        if key == "no_fly" and value is not None:
            _check_pairs(given.get(key, key), value)
            continue
        if key == "min_rate" and value is not None:
            _check_min_rate(value, given.get(key, key))
            continue
        hint = hints.get(key)
        if hint is not None and _fits(value, hint) is False:
            raise CLIError(
                f"{given.get(key, key)} must be {_describe(hint)}; got {_shown(value, hint)}"
            )
        if isinstance(value, float) and not math.isfinite(value) and key != "time_limit":
            raise CLIError(f"{given.get(key, key)} must be a finite number; got {value!r}")
        try:  # the range of a size-like option, named as the user gave it
            check_options({key: value})
        except TrajoptError as exc:
            raise CLIError(f"{given.get(key, key)}: {exc}") from None


def _check_min_rate(value: Any, source: str) -> None:
    if not isinstance(value, dict):
        raise CLIError(f'{source} must be a JSON object {{"UE index": bps/Hz}}; got {value!r}')
    for k, v in value.items():
        if not str(k).strip().isdigit():
            raise CLIError(f"{source}: key {k!r} is not a UE index (a whole number >= 0)")
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise CLIError(f"{source}: the rate of UE {k} must be a finite number; got {v!r}")
