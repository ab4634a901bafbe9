"""The teaching notebooks (``notebooks/*.ipynb``): committed clean, public API only, and they run.

Each notebook ends with ``assert`` cells checking its key claim live (the DP equals brute
force, the MIP equals the DP, the warm-started NLP is not below the DP...), so executing it
is a test: :class:`nbclient.NotebookClient` raises on the first failing cell.

The notebooks run in a kernel named ``python3``; the tests only run when that kernel starts
the interpreter running the tests (its ``argv[0]`` is ``"python"``-like, which
``jupyter_client`` resolves to ``sys.executable``, or is ``sys.executable`` itself), so that
the notebooks see the same ``trajopt`` as the rest of the suite.

They teach with the public API (:data:`PUBLIC_MODULES`; ``trajopt.explain`` shows the
formulations' pieces) so that a reader can run what they read, and they cite the
documentation, not the project's own records (:data:`FORBIDDEN_WORDS`).
"""

from __future__ import annotations

import ast
import os
import re
import sys
from pathlib import Path

import nbformat
import pytest

NOTEBOOK_DIR = Path(__file__).resolve().parent.parent / "notebooks"
#: The course, in order.
EXPECTED = (
    "01_network_and_channel.ipynb",
    "02_dynamic_programming.ipynb",
    "03_nlp_continuous.ipynb",
    "04_mip_time_expanded.ipynb",
    "05_comparison_kinematics.ipynb",
    "06_studies_quick.ipynb",
    "07_optimal_control.ipynb",
    "08_posing_constraints.ipynb",
    "09_several_uavs.ipynb",
)
#: Per-cell execution limit [s]: each notebook runs in well under a minute; this only
#: catches a hang.
CELL_TIMEOUT_S = 120
KERNEL = "python3"
#: The ``trajopt`` modules a notebook may import: the package and its public modules.
PUBLIC_MODULES = frozenset({"trajopt", "trajopt.compare", "trajopt.studies"})
#: Layers a notebook's code must not name, even without importing them.
INTERNAL = re.compile(r"\btrajopt\.(model|motion|problem|formulations|solvers|methods|util)\b")
#: Words of the project's own records, which a reader of the course has no use for.
FORBIDDEN_WORDS = re.compile(r"\b(issues?|contracts?)\b", re.IGNORECASE)
PACKAGE_DIR = NOTEBOOK_DIR.parent / "trajopt"


def _notebooks() -> list[Path]:
    return sorted(NOTEBOOK_DIR.glob("*.ipynb"))


def test_the_notebooks_are_there() -> None:
    assert tuple(p.name for p in _notebooks()) == EXPECTED


@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.stem)
def test_notebook_is_committed_without_outputs(path: Path) -> None:
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code, f"{path.name} has no code cell"
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [], f"{path.name} cell {i} has outputs"
            assert cell.execution_count is None, f"{path.name} cell {i} has an execution count"
        assert not cell.metadata, f"{path.name} cell {i} carries metadata {dict(cell.metadata)}"
    assert nb.metadata.get("kernelspec", {}).get("name") == KERNEL
    assert set(nb.metadata) <= {"kernelspec", "language_info"}, sorted(nb.metadata)
    # The key claims are asserted live: the last code cell checks them.
    assert "assert " in code[-1].source, f"{path.name} does not end with its checks"


def _is_module(dotted: str) -> bool:
    """Whether ``trajopt.x.y`` names a module or package of the source tree."""
    rel = Path(*dotted.split(".")[1:])
    return (PACKAGE_DIR / rel).with_suffix(".py").is_file() or (
        PACKAGE_DIR / rel / "__init__.py"
    ).is_file()


def _private_imports(source: str) -> list[str]:
    """The non-public ``trajopt`` modules a code cell imports or names.

    IPython magics and shell lines (``%...``, ``!...``) are dropped before parsing.
    ``from trajopt import x`` counts as importing ``trajopt.x`` when ``x`` is a module.
    """
    code = "\n".join(
        "" if line.lstrip().startswith(("%", "!")) else line for line in source.splitlines()
    )
    found: list[str] = []
    for node in ast.walk(ast.parse(code)):
        if isinstance(node, ast.Import):
            mods = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level:
            base = node.module or ""
            mods = [base] + [
                f"{base}.{a.name}" for a in node.names if _is_module(f"{base}.{a.name}")
            ]
        else:
            continue
        found += [
            m
            for m in mods
            if (m == "trajopt" or m.startswith("trajopt.")) and m not in PUBLIC_MODULES
        ]
    named = {f"trajopt.{m}" for m in INTERNAL.findall(code)}
    found += sorted(n for n in named if not any(f.startswith(n) for f in found))
    return found


@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.stem)
def test_notebook_uses_the_public_api_only(path: Path) -> None:
    nb = nbformat.read(path, as_version=4)
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            bad = _private_imports(cell.source)
            assert not bad, f"{path.name} cell {i} uses {sorted(set(bad))}"
        words = FORBIDDEN_WORDS.findall(cell.source)
        assert not words, f"{path.name} cell {i} mentions {sorted(set(words))}"


def test_the_public_api_check_can_fail() -> None:
    assert _private_imports("%matplotlib inline\nimport trajopt\nfrom trajopt import explain") == []
    assert _private_imports("from trajopt.compare import compare\nimport trajopt.studies") == []
    assert _private_imports("from trajopt import solve, channel_for") == []
    assert _private_imports("from trajopt.formulations.grid import Grid") == [
        "trajopt.formulations.grid"
    ]
    assert _private_imports("import trajopt.solvers.dp as dp") == ["trajopt.solvers.dp"]
    assert _private_imports("from trajopt import methods") == ["trajopt.methods"]
    assert _private_imports("from trajopt.model.channel import UAV_LINKS") == [
        "trajopt.model.channel"
    ]
    assert _private_imports("from trajopt.compare.comparison import compare") == [
        "trajopt.compare.comparison"
    ]
    assert _private_imports("import trajopt\nx = trajopt.methods.METHODS") == ["trajopt.methods"]
    assert FORBIDDEN_WORDS.findall("as the Contract says (issue 4)") == ["Contract", "issue"]
    assert not FORBIDDEN_WORDS.findall("the tissue of the contractor")


def _kernel_runs_this_interpreter() -> str | None:
    """None if kernel ``python3`` starts ``sys.executable``, else the reason it does not."""
    from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel

    try:
        spec = KernelSpecManager().get_kernel_spec(KERNEL)
    except NoSuchKernel:
        return f"no Jupyter kernel named {KERNEL!r} is installed (pip install ipykernel)"
    exe = spec.argv[0] if spec.argv else ""
    major, minor = sys.version_info[:2]
    if exe in {"python", f"python{major}", f"python{major}.{minor}"}:
        return None  # jupyter_client replaces it by sys.executable
    if os.path.realpath(exe) == os.path.realpath(sys.executable):
        return None
    return (
        f"kernel {KERNEL!r} runs {exe!r} (from {spec.resource_dir}), not this interpreter "
        f"{sys.executable!r}: the notebooks would not see the trajopt under test"
    )


def _execute(nb: nbformat.NotebookNode, cwd: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from nbclient import NotebookClient

    reason = _kernel_runs_this_interpreter()
    if reason is not None:
        pytest.skip(reason)
    monkeypatch.setenv("MPLBACKEND", "Agg")  # the kernel inherits the environment
    # ... and imports the trajopt of this checkout, as the suite does, not an installed one
    path = os.pathsep.join(filter(None, [str(PACKAGE_DIR.parent), os.environ.get("PYTHONPATH")]))
    monkeypatch.setenv("PYTHONPATH", path)
    monkeypatch.setenv("TMPDIR", str(cwd))  # temporary folders (notebook 6's sweep) go here
    client = NotebookClient(
        nb,
        timeout=CELL_TIMEOUT_S,
        kernel_name=KERNEL,
        resources={"metadata": {"path": str(cwd)}},  # the kernel's working folder
    )
    client.execute()


@pytest.mark.slow
def test_a_failing_assert_cell_fails_the_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The harness can fail: a notebook whose check does not hold raises."""
    from nbclient.exceptions import CellExecutionError

    nb = nbformat.v4.new_notebook()
    nb.cells = [
        nbformat.v4.new_code_cell("x = 1 + 1"),
        nbformat.v4.new_code_cell("assert x == 3, 'the claim does not hold'"),
    ]
    with pytest.raises(CellExecutionError, match="the claim does not hold"):
        _execute(nb, tmp_path, monkeypatch)


@pytest.mark.slow
def test_the_kernel_imports_this_checkout(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The notebooks run against the trajopt under test, not one the environment installed."""
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("import trajopt\nprint(trajopt.__file__)")]
    _execute(nb, tmp_path, monkeypatch)
    printed = "".join(o.get("text", "") for o in nb.cells[0].outputs).strip()
    assert Path(printed).resolve() == (PACKAGE_DIR / "__init__.py").resolve(), printed


@pytest.mark.slow
@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.stem)
def test_notebook_runs_and_its_checks_hold(
    path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    nb = nbformat.read(path, as_version=4)
    _execute(nb, tmp_path, monkeypatch)
    errors = [
        o
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.outputs
        if o.get("output_type") == "error"
    ]
    assert not errors
    executed = [c.execution_count for c in nb.cells if c.cell_type == "code"]
    assert all(n is not None for n in executed), f"{path.name}: some cells did not run"
