"""Exceptions raised by trajopt.

Every error caused by bad input derives from :class:`TrajoptError` (itself a
:class:`ValueError`), so that the command line can print its message on one line
and exit non-zero without a traceback.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable, Iterable, Mapping
from typing import Any, TypeVar

T = TypeVar("T")


class TrajoptError(ValueError):
    """Base class of every input error raised by trajopt."""


class ScenarioError(TrajoptError):
    """A scenario field is missing, malformed or out of its allowed range."""


class MissionError(TrajoptError):
    """The mission (T, start, destination) cannot be flown as asked."""


class OffGridError(MissionError):
    """A mission endpoint is not a node of the DP grid (the grid methods' refusal, which
    the front door completes with the methods that take any endpoint)."""


class UnknownNameError(TrajoptError, KeyError):
    """A name was looked up in a registry that does not hold it."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


def lookup(registry: dict[str, T], name: str, what: str) -> T:
    """Return ``registry[name]`` or raise an error listing the valid names.

    Parameters
    ----------
    registry
        The registry dict.
    name
        The name asked for.
    what
        What the registry holds, for the message (``"method"``, ``"objective"``...).
    """
    try:
        return registry[name]
    except (KeyError, TypeError):
        valid = ", ".join(sorted(registry))
        raise UnknownNameError(f"unknown {what} {name!r}; valid: {valid}") from None


def did_you_mean(unknown: Iterable[str], valid: Iterable[str]) -> str:
    """``"; did you mean X?"``, the closest valid name of each unknown one that has one
    (:func:`difflib.get_close_matches`, its default cutoff 0.6), or ``""``.

    >>> did_you_mean(["max_itr"], ["max_iter", "tol"])
    '; did you mean max_iter?'
    >>> did_you_mean(["--methd", "--sed"], ["--method", "--seed", "--T"])
    '; did you mean --method (for --methd), --seed (for --sed)?'
    """
    choices = list(valid)
    pairs = []
    for name in unknown:
        close = difflib.get_close_matches(name, choices, n=1)
        if close:
            pairs.append((name, close[0]))
    if not pairs:
        return ""
    if len(pairs) == 1:
        return f"; did you mean {pairs[0][1]}?"
    return "; did you mean " + ", ".join(f"{m} (for {n})" for n, m in pairs) + "?"


def checked_options(
    options: Any, solver: str, refusal: Callable[[dict[str, Any]], str | None]
) -> dict[str, Any]:
    """``solver_options`` as a plain dict (empty for None), or a one-line
    :class:`TrajoptError`: not a mapping whose keys are option names (strings), or options
    ``solver`` refuses, ``refusal(options)`` saying why (None: it takes them; not asked
    about no options)."""
    if options is None:
        return {}
    if not isinstance(options, Mapping) or not all(isinstance(k, str) for k in options):
        raise TrajoptError(f"solver_options must be a mapping of option names; got {options!r}")
    opts = dict(options)
    reason = refusal(opts) if opts else None
    if reason is not None:
        raise TrajoptError(f"solver_options {opts!r} refused by {solver}: {reason}")
    return opts
