"""Every request is bounded before it runs, and bad numbers get a clear error.

One test per probe of the review: each request ran for minutes, ended in a raw error or
gave a wrong reason before; now it is refused before anything runs, with exit status 2 and
one line naming the option and what would fit, or it is a :class:`TrajoptError` naming the
argument.
"""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path
from typing import Any

import pytest

import trajopt
from trajopt.cli import commands as cli
from trajopt.util import limits
from trajopt.util.io import JSONInputError, loads_json


def _main(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(list(argv))
    return code, out.getvalue(), err.getvalue()


def _refused(*argv: str) -> str:
    """The one line of a request refused with exit status 2 (and no traceback)."""
    code, out, err = _main(*argv)
    assert code == 2 and "Traceback" not in out + err, (code, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("trajopt: error: "), err
    return lines[0]


def _never(*args: Any, **kwargs: Any) -> Any:
    raise AssertionError("a refused request reached the solver")


@pytest.fixture
def no_solving(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """Run in a scratch folder, and fail if anything is solved, compared or swept."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv(limits.ENV_MAX_MEMORY_GB, raising=False)
    for name in ("solve", "compare", "compare_networks"):
        monkeypatch.setattr(cli, name, _never)
    import trajopt.studies

    monkeypatch.setattr(trajopt.studies, "reproduce", _never)
    return tmp_path


@pytest.fixture(scope="module")
def sc() -> trajopt.Scenario:
    return trajopt.make_scenario(0)


def _bound(line: str, pattern: str) -> float:
    m = re.search(pattern, line)
    assert m is not None, line
    return float(m.group(1))


def test_duplicate_keys_are_refused_naming_the_key(no_solving: Path) -> None:
    with pytest.raises(JSONInputError, match="gives the key 'h_uav' more than once"):
        loads_json('{"mbs": [[1, 1]], "ue": [[2, 2]], "h_uav": 100, "h_uav": 120}')
    with pytest.raises(JSONInputError, match="'c'"):
        loads_json('{"a": [{"c": 1, "c": 1}]}')
    assert loads_json('[{"c": 1}, {"c": 2}]') == [{"c": 1}, {"c": 2}]  # one key per object
    path = no_solving / "s.json"
    path.write_text('{"mbs": [[1, 1]], "ue": [[2, 2]], "h_uav": 100, "h_uav": 120}')
    assert "'h_uav'" in _refused("solve", str(path))
