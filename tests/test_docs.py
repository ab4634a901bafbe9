"""The documentation site builds from the repository with warnings as errors.

``docs/`` is a Sphinx project (``docs/conf.py``): MyST pages, autodoc of the numpy-style
docstrings, the notebooks of ``notebooks/`` executed by myst-nb (into a fresh cache here, so
that they run against the code under test). The ``test`` extra installs what the build needs
(the ``docs`` extra's packages), so ``.ci/run`` runs this test.
"""

from __future__ import annotations

import html
import inspect
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from problems import REPO_ROOT

DOCS = REPO_ROOT / "docs"


def _build_site(tmp: Path) -> str | None:
    """Build the site into ``tmp/html``; ``None`` on success, else the build's output."""
    out = tmp / "html"  # myst-nb's cache goes beside it: a fresh one, every notebook runs
    (tmp / "tmp").mkdir(exist_ok=True)  # the notebooks' temporary folders (notebook 6's sweep)
    command = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html"]
    proc = subprocess.run(
        [*command, "-d", str(tmp / "doctrees"), str(DOCS), str(out)],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        check=False,
        env={**os.environ, "MPLBACKEND": "Agg", "TMPDIR": str(tmp / "tmp")},
    )
    return None if proc.returncode == 0 else f"{proc.stderr[-5000:]}{proc.stdout[-2000:]}"


@pytest.fixture(scope="session")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The built site, once per test run: the build executes every notebook (a minute or two),
    so under pytest-xdist the first worker to need it builds it and the others wait for it
    and read it (a file lock in the run's shared temporary folder)."""
    pytest.importorskip("sphinx", reason="Sphinx is not installed: pip install '.[docs]'")
    pytest.importorskip("myst_nb", reason="myst-nb is not installed: pip install '.[docs]'")
    pytest.importorskip("furo", reason="furo is not installed: pip install '.[docs]'")
    from filelock import FileLock

    if "PYTEST_XDIST_WORKER" not in os.environ:  # one process: nothing to share
        tmp = tmp_path_factory.mktemp("docs")
        failure = _build_site(tmp)
        assert failure is None, f"sphinx-build failed:\n{failure}"
        return tmp / "html"
    shared = tmp_path_factory.getbasetemp().parent / "docs-site"  # one per run, every worker's
    verdict = shared / "verdict.txt"
    with FileLock(str(shared) + ".lock"):
        if not verdict.is_file():
            shared.mkdir(exist_ok=True)
            verdict.write_text(_build_site(shared) or "", encoding="utf-8")
    failure = verdict.read_text(encoding="utf-8")
    assert not failure, f"sphinx-build failed:\n{failure}"
    return shared / "html"


def _text(fragment: str) -> str:
    return html.unescape(re.sub(r"<[^>]+>", "", fragment))


@pytest.mark.slow
def test_api_page_documents_solve_with_its_signature(site: Path) -> None:
    import trajopt

    page = (site / "api.html").read_text(encoding="utf-8")
    match = re.search(r'<dt class="sig sig-object py" id="trajopt\.solve">(.*?)</dt>', page, re.S)
    assert match, "api.html has no entry for trajopt.solve"
    signature = " ".join(_text(match.group(1)).split())
    assert signature.startswith("trajopt.solve(")
    # Every parameter, with its default, in the order of the function's signature.
    at = 0
    for p in inspect.signature(trajopt.solve).parameters.values():
        if p.kind is p.VAR_KEYWORD:
            shown = f"**{p.name}"
        elif p.default is p.empty:
            shown = p.name
        else:
            shown = f"{p.name}: "
        found = signature.find(shown, at)
        assert found >= 0, f"{shown!r} missing from the signature {signature!r}"
        if p.default is not p.empty:
            assert f"= {p.default!r}" in signature[found:], (p.name, signature)
        at = found + len(shown)
    # The docstring is rendered with it (its numpy-style sections became fields).
    entry = page[match.end() : match.end() + 20000]
    assert "Parameters" in entry and "Returns" in entry and "Raises" in entry


def _entry_ids(page: str) -> set[str]:
    """The ids of the object descriptions (``<dt class="sig ..." id=...>``) and module
    targets of a built page."""
    ids = set(re.findall(r'<dt class="sig sig-object py" id="([^"]+)"', page))
    return ids | set(re.findall(r'id="(module-[^"]+)"', page))


def _places(name: str, obj: object) -> set[str]:
    """The ids under which ``trajopt.<name>`` may be documented: its exported name, the
    module that defines it (a registry's doc comment lives there), or, for a module, the
    module itself."""
    if inspect.ismodule(obj):
        return {f"trajopt.{name}", f"module-{obj.__name__}"}
    homes = {
        m.__name__
        for m in list(sys.modules.values())
        if getattr(m, "__name__", "").startswith("trajopt.") and getattr(m, name, None) is obj
    }
    return {f"trajopt.{name}"} | {f"{home}.{name}" for home in homes}


def _own_members(cls: type) -> list[str]:
    """The public methods and properties ``cls`` itself defines, with a docstring."""
    out = []
    for key, value in vars(cls).items():
        if key.startswith("_"):
            continue
        fn = value.__func__ if isinstance(value, classmethod | staticmethod) else value
        if (inspect.isfunction(fn) or isinstance(fn, property)) and (fn.__doc__ or "").strip():
            out.append(key)
    return out


def _site_ids(site: Path) -> dict[str, set[str]]:
    """The entry ids of every page of the site, by page (``api.html``, ``comparison.html``...)."""
    return {
        p.relative_to(site).as_posix(): _entry_ids(p.read_text(encoding="utf-8"))
        for p in site.rglob("*.html")
    }


def _absent_members(classes: dict[str, type], ids: set[str]) -> list[str]:
    """``where.member`` of every documented method and property of ``classes`` (by the id
    of the class's entry) that has no entry in ``ids``."""
    return [
        f"{where}.{member}"
        for where, cls in classes.items()
        for member in _own_members(cls)
        if f"{where}.{member}" not in ids
    ]


@pytest.mark.slow
def test_every_exported_name_has_an_entry_with_its_methods(site: Path) -> None:
    """Every name of ``trajopt.__all__`` has an entry on the API page, and every class's own
    documented methods and properties have theirs (``Scenario.from_json``, ``Result.save``,
    ``Problem.from_json``, the OCP trajectory's ``sample_state``...)."""
    import trajopt
    from trajopt.motion.ocp_trajectory import OCPTrajectory

    ids = _site_ids(site)["api.html"]
    missing = [n for n in trajopt.__all__ if not _places(n, getattr(trajopt, n)) & ids]
    assert not missing, f"api.html has no entry for trajopt.{', trajopt.'.join(missing)}"
    classes = {f"trajopt.{n}": getattr(trajopt, n) for n in trajopt.__all__}
    classes = {k: v for k, v in classes.items() if inspect.isclass(v)}
    classes["trajopt.motion.ocp_trajectory.OCPTrajectory"] = OCPTrajectory  # Result.trajectory
    absent = _absent_members(classes, ids)
    assert not absent, f"api.html does not render {absent}"
    for must in (
        "trajopt.Scenario.from_json",
        "trajopt.Result.summary",
        "trajopt.Problem.from_json",
    ):
        assert must in ids, must


@pytest.mark.slow
def test_every_name_of_the_comparison_module_has_an_entry_the_api_page_links(
    site: Path,
) -> None:
    """``trajopt.compare.__all__``: each name has an entry on the site (the comparison page
    documents the functions with the columns they write), with its class's methods, and the
    API page's *Comparison* table links to it."""
    import trajopt.compare

    by_page = _site_ids(site)
    api = (site / "api.html").read_text(encoding="utf-8")
    unlinked, classes = [], {}
    for name in trajopt.compare.__all__:
        obj = getattr(trajopt.compare, name)
        found = [(page, i) for page, ids in by_page.items() for i in _places(name, obj) & ids]
        assert found, f"the site has no entry for trajopt.compare.{name}"
        page, anchor = found[0]
        href = f"#{anchor}" if page == "api.html" else f"{page}#{anchor}"
        if f'href="{href}"' not in api:
            unlinked.append(f"{page}#{anchor}")
        if inspect.isclass(obj):
            classes[anchor] = obj
    assert not unlinked, f"api.html does not link {unlinked}"
    absent = _absent_members(classes, set().union(*by_page.values()))
    assert not absent, f"the site does not render {absent}"


@pytest.mark.slow
def test_the_signatures_read_as_written(site: Path) -> None:
    """Annotations and defaults as the code writes them: ``NDArray[np.float64]``, not its
    expansion, ``model=ROTARY_WING``, not its repr, and no signature left as raw text by a
    default that is no Python, on any page of the site but the notebooks."""
    text = _text((site / "api.html").read_text(encoding="utf-8"))
    scenario = re.search(r"class trajopt\.Scenario\((.*?)\)", text, re.S)
    assert scenario and "mbs: NDArray[np.float64]" in scenario.group(1), scenario
    assert "energy(trajectory: Trajectory, model: RotaryWing = ROTARY_WING)" in text
    unreadable_forms = (
        "ndarray[tuple",  # NDArray expanded
        "dtype[",
        "TypeAliasForwardRef",  # an alias inside a union
        "<factory>",  # a dataclass's default_factory
        "~typing.",  # a signature left as raw text
        "<module ",  # a default's repr, with the path of the machine that built the site
        "(*args, **kwargs)",  # a protocol's inherited constructor
    )
    for page in sorted(site.glob("*.html")):  # every reference page (the API, methods...)
        text = _text(page.read_text(encoding="utf-8"))
        for unreadable in unreadable_forms:
            at = text.find(unreadable)
            assert at < 0, (
                f"{page.name} shows {unreadable!r}: ...{text[max(0, at - 200) : at + 80]}..."
            )


@pytest.mark.slow
def test_every_page_and_notebook_is_rendered(site: Path) -> None:
    pages = {p.stem for p in DOCS.glob("*.md")} | {p.stem for p in DOCS.glob("*.rst")}
    for name in pages:
        assert (site / f"{name}.html").is_file(), f"docs/{name} was not rendered"
    for nb in (REPO_ROOT / "notebooks").glob("*.ipynb"):
        assert (site / "_notebooks" / f"{nb.stem}.html").is_file(), f"{nb.name} not rendered"
    methods = _text((site / "methods.html").read_text(encoding="utf-8"))
    from trajopt.methods import METHODS

    for name in METHODS:
        assert f'method="{name}"' in methods, f"methods.html lacks the registered method {name}"


#: A code cell that draws (a Matplotlib figure shown, an image displayed) or prints.
_DRAWS = re.compile(r"\bplt\.show\(\)|\bdisplay\(\s*Image\(")
_PRINTS = re.compile(r"\bprint\(")
_CELL = '<div class="cell docutils container">'


@pytest.mark.slow
def test_the_notebooks_ran_at_build_time_with_their_figures(site: Path) -> None:
    """Each notebook's page shows what it computed: every code cell that draws or prints has
    its output under it (a drawing one an image, a file of the site), its checks included."""
    import nbformat

    for path in sorted((REPO_ROOT / "notebooks").glob("*.ipynb")):
        code = [c.source for c in nbformat.read(path, as_version=4).cells if c.cell_type == "code"]
        page_path = site / "_notebooks" / f"{path.stem}.html"
        cells = page_path.read_text(encoding="utf-8").split(_CELL)[1:]
        assert len(cells) == len(code), f"{path.name}: {len(cells)} cells shown of {len(code)}"
        for i, (source, shown) in enumerate(zip(code, cells, strict=True)):
            if _DRAWS.search(source) or _PRINTS.search(source):
                assert "cell_output" in shown, f"{path.name} cell {i}: no output shown"
            if _DRAWS.search(source):
                images = re.findall(r'<img [^>]*src="([^"]+\.png)"', shown)
                assert images, f"{path.name} cell {i}: no figure shown"
                for src in images:
                    assert (page_path.parent / src).is_file(), f"{path.name}: {src} missing"
        assert any(_DRAWS.search(source) for source in code), f"{path.name} draws nothing"


@pytest.mark.slow
def test_the_model_page_is_typeset(site: Path) -> None:
    """The built model page carries its formulas as maths for MathJax, and no ``$`` of an
    unparsed one is left in its text."""
    page = (site / "model.html").read_text(encoding="utf-8")
    body = page[page.index('<article role="main"') : page.index("</article>")]
    maths = r'<(span|div) class="math notranslate nohighlight">.*?</\1>'
    assert len(re.findall(r'<div class="math notranslate nohighlight">', body)) >= 20
    prose = _text(re.sub(maths, "", body, flags=re.S))
    assert "$" not in prose, prose[max(0, prose.find("$") - 200) : prose.find("$") + 80]


def _dead_links(site: Path) -> list[str]:
    """``page -> href`` of every link (or image, script) of the site to a file it does not
    hold, or to an id its target page does not have (external links are not followed)."""
    pages = {p: p.read_text(encoding="utf-8") for p in site.rglob("*.html")}
    ids = {p: set(re.findall(r'\bid="([^"]+)"', text)) for p, text in pages.items()}
    dead = []
    for page, text in pages.items():
        for href in set(re.findall(r'\b(?:href|src)="([^"]*)"', text)):
            href = html.unescape(href)
            if re.match(r"[a-z][a-z0-9+.-]*:", href):  # https:, mailto:...
                continue
            path, _, fragment = href.partition("#")
            path = path.split("?")[0]
            target = (page.parent / path).resolve() if path else page
            if target.is_dir():
                target = target / "index.html"
            ok = target.is_file() and (
                not fragment or target.suffix != ".html" or fragment in ids.get(target, set())
            )
            if not ok:
                dead.append(f"{page.relative_to(site)} -> {href}")
    return sorted(dead)


@pytest.mark.slow
def test_every_link_of_the_site_resolves(site: Path, tmp_path: Path) -> None:
    """No page links a file the site does not hold (``model.html`` linked the repository's
    folder ``../tests/data``) or an anchor that is not there; the check itself can fail."""
    dead = _dead_links(site)
    assert not dead, f"{len(dead)} dead link(s): {dead[:20]}"
    (tmp_path / "a.html").write_text(
        '<p id="x"><a href="a.html#x">x</a> <a href="#y">y</a> <a href="../tests/data">d</a>'
        ' <a href="https://example.org/">e</a></p>',
        encoding="utf-8",
    )
    assert _dead_links(tmp_path) == ["a.html -> #y", "a.html -> ../tests/data"]


def test_the_readme_command_and_the_extras_build_it() -> None:
    """The README's command is the build above, and the test extra brings what it needs."""
    readme = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    assert ".venv/bin/pip install '.[docs]'" in readme
    assert ".venv/bin/sphinx-build -W --keep-going -b html docs docs/_build/html" in readme
    pyproject = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    extras = pyproject["project"]["optional-dependencies"]
    assert set(extras["docs"]) <= set(extras["test"]), "the test extra must install the docs'"


#: What marks a formula written as ASCII: a power, a root, a sum or product, a comparison, a
#: logarithm, an exponential, pi, or an arithmetic operator between spaces.
_ASCII_FORMULA = re.compile(
    r"\^|\bsqrt\b|\bsum_|\bprod_|<=|>=|!=|\bintegral\b|\blog(?:10|2)?\b|\bexp\(|\bpi\b|\s[-+*/]\s"
)


def _ascii_formulas(markdown: str) -> list[str]:
    """The code blocks and code spans of a MyST page that hold a formula (directives, such as
    ``{eval-rst}``, are not code)."""
    found = []
    blocks = re.findall(r"^[ \t]*```([^\n]*)\n(.*?)^[ \t]*```", markdown, re.M | re.S)
    found += [body.strip() for info, body in blocks if not info.strip().startswith("{")]
    prose = re.sub(r"^[ \t]*```.*?^[ \t]*```", "", markdown, flags=re.M | re.S)
    found += [span for span in re.findall(r"`([^`]+)`", prose) if _ASCII_FORMULA.search(span)]
    return found


def test_the_model_page_writes_its_formulas_as_maths() -> None:
    """docs/model.md states the model in typeset maths (MyST ``$...$`` and ``$$...$$``), not
    in code: no code block, and no code span holding a formula; code is for the names of
    fields, options and functions."""
    page = (DOCS / "model.md").read_text(encoding="utf-8")
    ascii_formulas = _ascii_formulas(page)
    assert not ascii_formulas, f"docs/model.md writes formulas as code: {ascii_formulas[:10]}"
    displays = re.findall(r"^[ \t]*\$\$\n(.*?)^[ \t]*\$\$", page, re.M | re.S)
    hata = "69.55 + 26.16 \\log f - 13.82 \\log h_b"
    assert any(hata in d for d in displays), "the Hata loss is not a displayed formula"
    # The check can fail: the forms it catches.
    assert _ascii_formulas("`L = 20 log d` and\n```\nm = floor(r sqrt(a b) - 1)\n```\n") == [
        "m = floor(r sqrt(a b) - 1)",
        "L = 20 log d",
    ]
    assert _ascii_formulas('`uav_link = "fspl"`, `numpy.percentile(R, 5)`') == []


def test_the_comparison_page_describes_every_column() -> None:
    from trajopt.compare.comparison import CSV_COLUMNS

    page = (DOCS / "comparison.md").read_text(encoding="utf-8")
    missing = [c for c in CSV_COLUMNS if f"`{c}`" not in page]
    assert not missing, f"docs/comparison.md does not describe the column(s) {missing}"
