"""Every command of the README runs as written.

The ``trajopt`` lines of the README's fenced ``bash`` blocks are a synopsis: ``[...]`` is an
optional part, ``a|b`` (inside a word, or between the parts of a ``[...]``) a choice. Each line
is run, in README order, in one temporary folder through :func:`trajopt.cli.main` in this
process, as these variants: every optional part left out and the first of each choice (the
shortest form); every optional part given with the first of each choice (the longest form);
and the longest form once more for each other alternative of each choice. Each must exit with
status 0 (or as :func:`_expected` says). The words in capitals stand for what the line before
produced or for a name of the reader's (:data:`PLACEHOLDERS`); ``...`` after a comma-separated
list (``dp,mip,...``) stands for more of the same and is dropped. The README's ``python``
blocks run through ``exec`` in the same folder, with Matplotlib's Agg backend.

What is not run, and why, is listed here: :data:`NOT_TRAJOPT_LINES` (lines that install),
:data:`LEFT_OUT` (optional parts that need something this test cannot give) and
:func:`_excluded` (variants too long for the test suite); :func:`_expected` holds the one
variant that the README says fails, and how.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from problems import REPO_ROOT

README = REPO_ROOT / "README.md"

#: What the capitalised words of the synopsis stand for.
PLACEHOLDERS: dict[str, list[str]] = {
    "SCEN.json": ["scen.json"],  # written by ``trajopt scenario ... --out scen.json``
    "RESULT.json": ["result.json"],  # written by ``trajopt solve ... --out result.json``
    "S": ["7"],  # a seed
    "DIR": ["out"],  # an output folder (one per command: ``out-compare``, ...)
    "COMMAND": ["scenario", "--seed", "7", "--out", "scen.json"],  # any command
}

#: Lines of the bash blocks that are not ``trajopt`` commands, by how they start, and why they
#: are not run here.
NOT_TRAJOPT_LINES: dict[str, str] = {
    "python3 -m venv .venv && .venv/bin/pip install . &&": (
        "the quick start installs into a new virtual environment (.ci/run does this); its "
        "trajopt part, 'trajopt compare --out DIR', is the shortest form of the compare line"
    ),
    "python3 -m venv .venv && .venv/bin/pip install '.[test]' &&": (
        "installs the test extra and runs this test suite (.ci/run does exactly this)"
    ),
}

#: Optional parts left out of every variant, by their first word, and why.
LEFT_OUT: dict[str, str] = {
    "--cluster": "needs a running Dask scheduler at tcp://HOST:PORT",
}


def _excluded(argv: list[str]) -> str | None:
    """Why a variant is not run (None: it is)."""
    if argv[:1] == ["reproduce"] and "--quick" not in argv:
        return (
            "the full sweep of the paper's studies takes about 100 s on 2 cores "
            "(benchmarks/bench_studies.py); its --quick variants run here"
        )
    if argv[:1] == ["compare"] and "--preset" in argv:
        return (
            "the city problem's comparison takes about 2 minutes on 2 cores, its OCP rows most "
            "of it (docs/scaling.md); tests/test_presets.py builds it and checks it"
        )
    if argv[:3] == ["solve", "--method", "ocp"] and "fatrop" in argv:
        return (
            "the OCP under fatrop takes about 30 s on 2 cores (IPOPT: 2 s); the OCP's own "
            "tests run fatrop, and the IPOPT variants of the line run here"
        )
    return None


def _expected(argv: list[str]) -> tuple[int, str]:
    """The exit status a variant must end with, and a text its output must hold."""
    if argv[:3] == ["solve", "--method", "mip"] and _has(argv, "--max-path-length", "1600"):
        if _has(argv, "--max-hover-steps", "2"):
            # The README says so: with every bracketed option at once the MIP line is
            # infeasible (1600 m allow at most 13 moves of the 30 steps, 2 hover steps need
            # at least 28), and trajopt says why and exits 1.
            return 1, "infeasible"
    return 0, ""


def _has(argv: list[str], flag: str, value: str) -> bool:
    return any(a == flag and b == value for a, b in itertools.pairwise(argv))


# -- the README ---------------------------------------------------------------------------------
def _blocks(language: str) -> list[str]:
    text = README.read_text(encoding="utf-8")
    return re.findall(rf"^```{language}\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL)


def _lines(block: str) -> list[str]:
    """The block's command lines, continuation lines (ending in a backslash) joined."""
    joined = re.sub(r"\\\n", " ", block)
    return [line.strip() for line in joined.splitlines() if line.strip()]


# -- the synopsis -------------------------------------------------------------------------------
_OPEN, _CLOSE, _BAR = "\x00[", "\x00]", "\x00|"


@dataclass
class _Choice:
    """``a|b`` in a word: one of the words."""

    words: list[str]


@dataclass
class _Optional:
    """``[x | y]``: nothing, or one of the alternatives (each a sequence)."""

    alternatives: list[list[object]] = field(default_factory=list)


def _tokens(line: str) -> list[str]:
    """Words, without quotes (a quoted ``[`` is text); structure as the markers above."""
    out: list[str] = []
    word: list[str] = []
    quote: str | None = None
    started = False

    def flush() -> None:
        nonlocal started
        if started:
            text = "".join(word)
            out.append(_BAR if text == "|" and not quoted[0] else text)
        word.clear()
        started = False
        quoted[0] = False

    quoted = [False]
    for ch in line:
        if quote is not None:
            if ch == quote:
                quote = None
            else:
                word.append(ch)
            continue
        if ch in "'\"":
            quote, started, quoted[0] = ch, True, True
        elif ch == "#" and not started:
            break  # a comment
        elif ch.isspace():
            flush()
        elif ch in "[]":
            flush()
            out.append(_OPEN if ch == "[" else _CLOSE)
        else:
            word.append(ch)
            started = True
    assert quote is None, f"unbalanced quote in {line!r}"
    flush()
    return out


def _parse(tokens: list[str]) -> list[object]:
    """The sequence of words, choices and optional parts of a line."""

    def seq(i: int, inside: bool) -> tuple[list[list[object]], int]:
        alternatives: list[list[object]] = [[]]
        while i < len(tokens):
            tok = tokens[i]
            if tok == _CLOSE:
                assert inside, f"unbalanced ] in {tokens}"
                return alternatives, i + 1
            if tok == _BAR:
                assert inside, f"| outside [...] in {tokens}"
                alternatives.append([])
                i += 1
            elif tok == _OPEN:
                inner, i = seq(i + 1, True)
                alternatives[-1].append(_Optional(inner))
            else:
                item = _Choice(tok.split("|")) if "|" in tok else tok
                alternatives[-1].append(item)
                i += 1
        assert not inside, f"unbalanced [ in {tokens}"
        return alternatives, i

    (top,), _ = seq(0, False)
    return top


def _choices(items: list[object]) -> Iterator[tuple[int, int]]:
    """(id, number of alternatives) of every choice in ``items``, nested ones included."""
    for item in items:
        if isinstance(item, _Choice):
            yield id(item), len(item.words)
        elif isinstance(item, _Optional):
            if len(item.alternatives) > 1:
                yield id(item), len(item.alternatives)
            for alt in item.alternatives:
                yield from _choices(alt)


def _render(items: list[object], longest: bool, picks: dict[int, int]) -> list[str]:
    out: list[str] = []
    for item in items:
        if isinstance(item, _Choice):
            out.append(item.words[picks.get(id(item), 0)])
        elif isinstance(item, _Optional):
            first = item.alternatives[0][0] if item.alternatives[0] else None
            if longest and first not in LEFT_OUT:
                alt = item.alternatives[picks.get(id(item), 0)]
                out += _render(alt, longest, picks)
        else:
            out.append(item)
    return out


def _substitute(words: list[str]) -> list[str]:
    out: list[str] = []
    for w in words:
        if w == "...":
            continue
        w = w.removesuffix(",...")
        out += PLACEHOLDERS.get(w, [w])
    if "out" in out:  # one output folder per command
        out[out.index("out")] = f"out-{out[0]}"
    return out


def _variants(line: str) -> list[list[str]]:
    items = _parse(_tokens(line))
    assert items and items[0] == "trajopt", line
    forms = [_render(items, False, {}), _render(items, True, {})]
    for site, n in _choices(items):
        forms += [_render(items, True, {site: k}) for k in range(1, n)]
    unique: list[list[str]] = []
    for form in forms:
        argv = _substitute(form[1:])
        if argv not in unique:
            unique.append(argv)
    return unique


def _cases() -> list[pytest.param]:
    cases = []
    for block in _blocks("bash"):
        for line in _lines(block):
            if not line.startswith("trajopt "):
                continue
            for argv in _variants(line):
                reason = _excluded(argv)
                marks = [pytest.mark.skip(reason=reason)] if reason else []
                cases.append(pytest.param(argv, id=" ".join(argv), marks=marks))
    return cases


# -- the tests ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The folder every command runs in, with the placeholder files already there (the
    README's own lines rewrite them in order), so that any one case also runs alone."""
    from trajopt.cli import main

    path = tmp_path_factory.mktemp("readme")
    cwd = Path.cwd()
    os.chdir(path)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            assert main(["scenario", "--seed", "7", "--out", "scen.json"]) == 0
            assert main(["solve", "scen.json", "--out", "result.json"]) == 0
    finally:
        os.chdir(cwd)
    return path


def test_the_synopsis_is_read_as_documented() -> None:
    line = "trajopt solve [SCEN.json | --seed S [--x 2]] --m a|b [--q '[[1, 2]]'] --out DIR  # c"
    assert _variants(line) == [
        ["solve", "--m", "a", "--out", "out-solve"],
        ["solve", "scen.json", "--m", "a", "--q", "[[1, 2]]", "--out", "out-solve"],
        ["solve", "--seed", "7", "--x", "2", "--m", "a", "--q", "[[1, 2]]", "--out", "out-solve"],
        ["solve", "scen.json", "--m", "b", "--q", "[[1, 2]]", "--out", "out-solve"],
    ]


def test_every_bash_line_is_run_or_excluded_with_a_reason() -> None:
    lines = [line for block in _blocks("bash") for line in _lines(block)]
    assert any(line.startswith("trajopt ") for line in lines)
    for line in lines:
        if not line.startswith("trajopt "):
            assert any(line.startswith(p) for p in NOT_TRAJOPT_LINES), (
                f"README line {line!r} is neither a trajopt command nor excluded with a reason"
            )


@pytest.mark.slow  # every command of the README, run: minutes in all
@pytest.mark.parametrize("argv", _cases())
def test_readme_command(
    argv: list[str], workdir: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    from trajopt.cli import main

    monkeypatch.chdir(workdir)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    code = main(argv)
    captured = capsys.readouterr()
    expected, text = _expected(argv)
    said = captured.err or captured.out
    assert code == expected, f"trajopt {' '.join(argv)} exited {code}, not {expected}: {said}"
    assert text in captured.out + captured.err, f"{text!r} not in the output: {said}"


@pytest.mark.slow  # the API tour solves with every method
@pytest.mark.parametrize("index", range(len(_blocks("python"))))
def test_readme_python_block(index: int, workdir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import matplotlib

    matplotlib.use("Agg")
    monkeypatch.chdir(workdir)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    code = _blocks("python")[index]
    with contextlib.redirect_stdout(io.StringIO()):
        exec(compile(code, f"README.md python block {index}", "exec"), {"__name__": "__readme__"})


# -- what the README states of the registry and of the outputs ---------------------------------
def _paragraph(text: str, opening: str) -> str:
    """The paragraph of ``text`` (blank-line separated) that holds ``opening``."""
    found = [p for p in re.split(r"\n\s*\n", text) if opening in " ".join(p.split())]
    assert len(found) == 1, f"{len(found)} paragraphs hold {opening!r}"
    return " ".join(found[0].split())


def test_the_readme_lists_every_registered_method() -> None:
    import trajopt

    line = _paragraph(README.read_text(encoding="utf-8"), "`trajopt.METHODS` is the registry")
    listed = re.search(r"registry of methods \(([^;]*);", line)
    assert listed, line
    named = re.findall(r"`([^`]+)`", listed.group(1))
    assert named == list(trajopt.METHODS), (
        f"the README lists {named}, METHODS holds {list(trajopt.METHODS)}"
    )


_COUNTS = {"two": 2, "three": 3, "four": 4, "five": 5, "six": 6}


@pytest.mark.slow  # a comparison with an NLP row, to write every figure
def test_the_figures_compare_writes_are_those_the_pages_name(tmp_path: Path) -> None:
    import trajopt
    from trajopt.compare import compare
    from trajopt.compare.comparison import write_outputs

    sc = trajopt.make_scenario(seed=0, n_ue=10)
    comp = compare(sc, T=160.0, methods=["dp", "ipopt-warm"])  # an NLP row: its convergence
    written = {p.name for p in write_outputs([comp], tmp_path) if p.suffix == ".png"}
    readme = README.read_text(encoding="utf-8")
    index = (REPO_ROOT / "docs" / "index.md").read_text(encoding="utf-8")
    pages = {
        "README quick start": _paragraph(readme, "best trajectory within all limits"),
        "README, trajopt compare": _paragraph(readme, "`trajopt compare` runs the default rows"),
        "docs/index.md": _paragraph(index, "solves the paper's default scenario"),
    }
    for where, text in pages.items():
        assert set(re.findall(r"`([\w-]+\.png)`", text)) == written, (where, written, text)
        count = re.search(r"\b(" + "|".join(_COUNTS) + r") figures\b", text)
        if count:
            assert _COUNTS[count.group(1)] == len(written), (where, count.group(0))
