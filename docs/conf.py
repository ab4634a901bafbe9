"""Sphinx configuration of trajopt's documentation site.

Build it from the repository root (README, *Development*)::

    sphinx-build -W --keep-going -b html docs docs/_build/html

Sphinx rather than MkDocs: the API reference is autodoc of numpy-style docstrings with maths,
which is what users of SciPy, CVXPY and CasADi read. The Markdown pages are MyST (myst-parser,
through myst-nb), the notebooks in ``notebooks/`` are executed by myst-nb when the site is built,
so that their figures and printed numbers appear (committed without outputs, they would show
code only), and the theme is furo.
"""

from __future__ import annotations

import importlib
import inspect
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

from docutils import nodes
from docutils.parsers.rst import Directive
from docutils.statemachine import StringList
from sphinx.util.nodes import nested_parse_with_titles

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(ROOT))
# The notebooks' kernels, which the build starts and which inherit its environment, import the
# same trajopt, not the one the environment has installed (which may be another checkout's).
os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))

import trajopt  # noqa: E402  (after the path: the checkout's trajopt, installed or not)
from trajopt.methods import METHODS  # noqa: E402

project = "trajopt"
author = "trajopt developers"
copyright = "trajopt developers"
version = release = trajopt.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "myst_nb",  # the MyST Markdown parser (myst-parser) and the notebook reader
]

exclude_patterns = ["_build", "Thumbs.db", ".DS_Store", "**.ipynb_checkpoints"]
root_doc = "index"

# numpy-style docstrings (napoleon); cross-references to names Sphinx cannot resolve (types
# written in prose, such as ``(N+1, 2) array_like``) are left as text, not warned about.
napoleon_google_docstring = False
napoleon_numpy_docstring = True
nitpicky = False
autodoc_member_order = "bysource"
autodoc_typehints = "signature"
# numpy.typing.ArrayLike shown by its name, not expanded into its long union, and NDArray as
# written (``NDArray[np.float64]``), not as ``ndarray[tuple[Any, ...], dtype[float64]]``.
autodoc_type_aliases = {
    "ArrayLike": "ArrayLike",
    "NDArray": "NDArray",
    "Array": "NDArray[np.float64]",
}
# Defaults as the code writes them (``model=ROTARY_WING``, ``xp=np``), not as their reprs (the
# eight fields of a RotaryWing, a module's path on the machine that built the site).
autodoc_preserve_defaults = True
# No default options: a ``:members:`` of api.rst lists the class's methods and properties
# (a default of ``"members": False`` overrode it, and the reference showed no method).
autosummary_generate = False  # tables only: the entries are autodoc'ed on the API page itself

# MyST: $...$ and $$...$$ maths (MathJax), ::: fences, definition lists.
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

# The notebooks are executed at build time, their outputs cached by jupyter-cache in
# docs/_build/.jupyter_cache (beside the html folder): a notebook whose code cells are unchanged
# is not run again, so only the first build pays for them (about 1.5 minutes on 2 cores, the
# Dask sweep of notebook 6 the longest). Its cache is not keyed on trajopt's own code: after
# changing the package, delete the folder (or build into a fresh one, as the tests do) to see
# the notebooks as they run now. Each runs in a temporary folder; a failing cell, one of the
# assert cells checking a notebook's claims included, fails the build. A cell may take 120 s
# (each notebook runs in well under a minute: the limit only catches a hang).
nb_execution_mode = "cache"
nb_execution_in_temp = True
nb_execution_raise_on_error = True
nb_execution_show_tb = True
nb_execution_timeout = 120

html_theme = "furo"
html_title = f"trajopt {release}"
html_static_path: list[str] = []


# -- the notebooks ------------------------------------------------------------------------------
# They live in notebooks/, outside the source folder: each build copies them into
# docs/_notebooks/ (ignored by git), replacing a file only when it changed so that Sphinx does
# not re-read it, and atomically so that two builds at once never read half a file.
NOTEBOOKS_SRC = ROOT / "notebooks"
NOTEBOOKS_DST = DOCS / "_notebooks"


def _copy_notebooks() -> None:
    NOTEBOOKS_DST.mkdir(exist_ok=True)
    wanted = {p.name for p in NOTEBOOKS_SRC.glob("*.ipynb")}
    for stale in NOTEBOOKS_DST.glob("*.ipynb"):
        if stale.name not in wanted:
            stale.unlink()
    for name in sorted(wanted):
        src, dst = NOTEBOOKS_SRC / name, NOTEBOOKS_DST / name
        data = src.read_bytes()
        if dst.exists() and dst.read_bytes() == data:
            continue
        fd, tmp = tempfile.mkstemp(dir=NOTEBOOKS_DST, suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        shutil.copystat(src, tmp)
        os.replace(tmp, dst)


_copy_notebooks()


# -- the methods page ---------------------------------------------------------------------------
class RegisteredMethods(Directive):
    """``.. trajopt-methods::``: one section per entry of :data:`trajopt.methods.METHODS`,
    with its description and the autodoc of its run function (its options), so that the page
    follows the registry: a method added to it appears without editing the page."""

    has_content = False

    def run(self) -> list[nodes.Node]:
        lines: list[str] = []
        for name, method in METHODS.items():
            target = method.target if isinstance(method.target, str) else None
            if target is None:
                fn = method.run
                target = f"{fn.__module__}:{fn.__qualname__}"
            module, _, func = target.partition(":")
            title = f'``method="{name}"``'
            lines += [title, "-" * len(title), ""]
            lines += [method.description[0].upper() + method.description[1:] + ".", ""]
            opts = ", ".join(f"``{o}``" for o in method.options) or "none"
            lines += [f"Options: {opts}.", ""]
            if method.claim != "none":
                lines += [f"Claim checked by the conformance tests: ``{method.claim}``.", ""]
            lines += [f".. autofunction:: {module}.{func}", ""]
        container = nodes.section()
        container.document = self.state.document
        nested_parse_with_titles(self.state, StringList(lines, source="METHODS"), container)
        return container.children


def _describe(entry: object) -> tuple[str, bool]:
    """The entry's description, and whether it is reST (a docstring) or plain text."""
    for attr in ("description", "title"):
        text = getattr(entry, attr, None)
        if isinstance(text, str) and text:
            return text, False
    doc = (getattr(entry, "__doc__", None) or "").strip()
    return (doc.split("\n\n")[0] if doc else ""), True


class RegistryTable(Directive):
    """``.. trajopt-registry:: module.NAME``: a table of a registry's keys and descriptions,
    read from the registry when the site is built (so it lists what is registered)."""

    required_arguments = 1

    def run(self) -> list[nodes.Node]:
        module, _, name = self.arguments[0].rpartition(".")
        registry = getattr(importlib.import_module(module), name)
        group = nodes.tgroup(cols=2)
        group += [nodes.colspec(colwidth=1), nodes.colspec(colwidth=4)]
        head, body = nodes.thead(), nodes.tbody()
        row = nodes.row()
        row += [nodes.entry("", nodes.paragraph(t, t)) for t in ("name", "what it is")]
        head += row
        for key, entry in registry.items():
            text, rst = _describe(entry)
            cell = nodes.entry()
            if rst:  # a docstring's first paragraph: its roles and literals rendered
                self.state.nested_parse(StringList(text.splitlines(), source=name), 0, cell)
            else:  # plain text, shown as written (a "|" is no substitution)
                cell += nodes.paragraph(text, text)
            row = nodes.row()
            row += nodes.entry("", nodes.paragraph("", "", nodes.literal(str(key), str(key))))
            row += cell
            body += row
        group += [head, body]
        return [nodes.table("", group)]


_ALIAS_REPR = re.compile(r"TypeAliasForwardRef\('([^']*)'\)")


def _fix_signature(app, what, name, obj, options, signature, return_annotation):
    """Show an alias of ``autodoc_type_aliases`` by its name also inside a union (Sphinx 9
    prints ``ArrayLike | Trajectory`` as ``TypeAliasForwardRef('ArrayLike') | Trajectory``),
    and a dataclass field's ``default_factory`` as ``...`` (its ``<factory>`` is no Python,
    so the whole signature would be shown as raw text, ``~`` prefixes and all). A protocol
    (:class:`trajopt.Trajectory`) is not constructed: no ``(*args, **kwargs)`` for it."""
    if signature is None:
        return None
    if what == "class" and getattr(obj, "_is_protocol", False):
        return "", None

    def fix(text: str) -> str:
        return _ALIAS_REPR.sub(r"\1", text).replace("= <factory>", "= ...")

    return fix(signature), None if return_annotation is None else fix(return_annotation)


def _listed_in_attributes(member: object, name: str) -> bool:
    """Whether ``member``, a property, is listed in the *Attributes* section of its class's
    docstring (``dt : float [s]``), which napoleon already renders as the entry of ``name``."""
    fn = getattr(member, "fget", None) or getattr(member, "func", None)  # property, cached
    if fn is None or not hasattr(fn, "__qualname__"):
        return False
    owner: object = sys.modules.get(fn.__module__)
    for part in fn.__qualname__.split(".")[:-1]:
        owner = getattr(owner, part, None)
    section = (inspect.getdoc(owner) or "").partition("Attributes\n----------\n")[2]
    section = re.split(r"\n\S[^\n]*\n-{3,}\n", section)[0]  # up to the next section
    return re.search(rf"^{re.escape(name)}(\s*:|\s*$)", section, re.M) is not None


def _skip_listed_attribute(app, what, name, obj, skip, options):
    """A property its class lists under *Attributes* has one entry, that one, not a second
    from autodoc (a duplicate object description, which fails the build)."""
    if what == "class" and _listed_in_attributes(obj, name):
        return True
    return None


class SupportMatrix(Directive):
    """``.. trajopt-support::``: which method honours which constraint and objective, read
    from the methods' registry (:func:`trajopt.methods.support_matrix`) at build time."""

    has_content = False

    def run(self) -> list[nodes.Node]:
        from trajopt.methods import SUPPORT_COLUMNS, support_matrix

        matrix = support_matrix()
        cols = ("method", *SUPPORT_COLUMNS)
        group = nodes.tgroup(cols=len(cols))
        group += [nodes.colspec(colwidth=1) for _ in cols]
        head, body = nodes.thead(), nodes.tbody()
        row = nodes.row()
        row += [nodes.entry("", nodes.paragraph(c, c)) for c in cols]
        head += row
        for name, cells in matrix.items():
            row = nodes.row()
            row += nodes.entry("", nodes.paragraph("", "", nodes.literal(name, name)))
            row += [nodes.entry("", nodes.paragraph(cells[c], cells[c])) for c in SUPPORT_COLUMNS]
            body += row
        group += [head, body]
        return [nodes.table("", group)]


def setup(app):  # Sphinx's hook
    app.connect("autodoc-process-signature", _fix_signature)
    app.connect("autodoc-skip-member", _skip_listed_attribute)
    app.add_directive("trajopt-methods", RegisteredMethods)
    app.add_directive("trajopt-registry", RegistryTable)
    app.add_directive("trajopt-support", SupportMatrix)
    return {"parallel_read_safe": True}
