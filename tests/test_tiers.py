"""The fast tier (``pytest -m "not slow"``, what a contributor runs while working) keeps its
shape: every test file contributes to it, every registered method keeps fast conformance
cases against brute force, and CI still runs everything.

The tier is read as pytest collects it, in a subprocess (the markers of parametrised cases
included), not from the source.
"""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
from problems import REPO_ROOT
from tiers import mark_beyond_the_first

from trajopt.methods import METHODS

TESTS = REPO_ROOT / "tests"


def _collected(marker: str) -> list[str]:
    """Node ids ``-m marker`` selects, as pytest collects the suite."""
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
         "-m", marker, str(TESTS)],
        cwd=REPO_ROOT, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return [line for line in proc.stdout.splitlines() if "::" in line]


@pytest.fixture(scope="module")
def fast() -> list[str]:
    return _collected("not slow")


@pytest.mark.slow
def test_every_test_file_has_a_fast_test(fast: list[str]) -> None:
    files = {p.name for p in TESTS.glob("test_*.py")}
    covered = {nodeid.split("::")[0].rpartition("/")[2] for nodeid in fast}
    assert files <= covered, f"test files with no test outside slow: {sorted(files - covered)}"


@pytest.mark.slow
def test_every_method_keeps_fast_conformance_cases(fast: list[str]) -> None:
    """Each registered method is checked against brute force in the fast tier."""
    case = re.compile(r"test_conformance\.py::test_every_method_on_every_objective\[(.*)\]$")
    ids = [f"-{m.group(1)}-" for m in map(case.search, fast) if m]
    missing = [name for name in METHODS if not any(f"-{name}-" in i for i in ids)]
    assert not missing, f"methods with no fast conformance case: {missing}"


def test_ci_runs_every_tier() -> None:
    """.ci/run runs plain pytest: no marker expression deselects the slow tests there."""
    script = (REPO_ROOT / ".ci" / "run").read_text(encoding="utf-8")
    runs = [line.partition("-m pytest")[2] for line in script.splitlines() if "-m pytest" in line]
    assert runs, ".ci/run runs no pytest"
    assert not [args for args in runs if re.search(r"(^|\s)-[mk](\s|$)", args)], runs


class _Item:
    def __init__(self, nodeid: str, one_fast: bool) -> None:
        self.nodeid = nodeid
        self.marks = ["one_fast"] if one_fast else []

    def get_closest_marker(self, name: str) -> str | None:
        return name if name in self.marks else None

    def add_marker(self, mark: pytest.MarkDecorator) -> None:
        self.marks.append(mark.name)


def test_a_family_keeps_its_first_case_alone() -> None:
    items = [
        _Item("tests/test_a.py::test_f[0]", True),
        _Item("tests/test_a.py::test_f[1]", True),
        _Item("tests/test_a.py::test_g", False),
        _Item("tests/test_a.py::test_f[2]", True),
        _Item("tests/test_b.py::test_f[0]", True),
        _Item("tests/test_a.py::test_h[0]", False),
        _Item("tests/test_a.py::test_h[1]", False),
    ]
    mark_beyond_the_first(items)
    slow = [i.nodeid for i in items if "slow" in i.marks]
    assert slow == ["tests/test_a.py::test_f[1]", "tests/test_a.py::test_f[2]"]
