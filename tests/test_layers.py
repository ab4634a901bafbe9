"""The package's layers, read from its source: every module in one layer, imports only
downwards (imports inside functions included; ``if TYPE_CHECKING:`` aside), no cycle, at most
six flat modules, an ``import trajopt`` that loads no heavy backend, and no POSIX-only module.

Layers, bottom up (:data:`LAYERS`; ``docs/extending.md`` draws them): the base (errors,
statuses, small helpers); the world (``model``); trajectories and vehicles (``motion``); what
is optimised (``problem``) and what comes back (``result``); ``formulations`` (build a
programme, import no solver); ``solvers`` (run one); ``methods`` (pipelines of steps); the
front door (``api``); ``compare``; ``studies``; ``cli``; the package's face on top.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "trajopt"

#: The layers, lowest first: a module may import its own layer and those below it.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("trajopt.errors", "trajopt.status", "trajopt.util"),
    ("trajopt.model",),
    ("trajopt.motion",),
    ("trajopt.problem",),
    ("trajopt.result",),
    ("trajopt.formulations",),
    ("trajopt.solvers",),
    ("trajopt.methods",),
    ("trajopt.api",),
    ("trajopt.compare",),
    ("trajopt.studies",),
    ("trajopt.cli",),
    ("trajopt",),  # the package's face: it hands the public names on
)
#: Most modules that may stand flat at the top of the package (``__init__`` aside).
MAX_FLAT_MODULES = 6


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(path: Path, name: str, known: set[str]) -> set[str]:
    """Every trajopt module ``name`` imports, at any depth of its code (not under
    ``if TYPE_CHECKING:``, which never runs)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    is_pkg = path.name == "__init__.py"
    found: set[str] = set()

    def resolve(target: str) -> None:
        while target and target not in known:
            target = target.rpartition(".")[0]
        if target:
            found.add(target)

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            for alias in node.names:
                resolve(alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name if is_pkg else name.rpartition(".")[0]
                for _ in range(node.level - 1):
                    base = base.rpartition(".")[0]
                module = f"{base}.{node.module}" if node.module else base
            else:
                module = node.module or ""
            for alias in node.names:
                sub = f"{module}.{alias.name}"
                resolve(sub if sub in known else module)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    found.discard(name)
    return {m for m in found if m == "trajopt" or m.startswith("trajopt.")}


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    mods = _modules()
    known = set(mods)
    return {name: _imports(path, name, known) for name, path in mods.items()}


def _under(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def _layer(module: str) -> int | None:
    """The index in :data:`LAYERS` of ``module`` (the longest prefix that holds it)."""
    best: tuple[int, int] | None = None
    for i, prefixes in enumerate(LAYERS):
        for p in prefixes:
            if _under(module, p) and (best is None or len(p) > best[0]):
                best = (len(p), i)
    return None if best is None else best[1]


def test_the_graph_is_read(graph: dict[str, set[str]]) -> None:
    # The reader itself must see imports at module level and inside functions.
    assert "trajopt.formulations.grid" in graph["trajopt.methods.dp"]
    assert "trajopt.solvers.dp" in graph["trajopt.methods.dp"]
    assert "trajopt.solvers.dp" in graph["trajopt.compare.explain"]  # inside a function
    assert len(graph) > 30


def test_every_module_is_in_a_layer(graph: dict[str, set[str]]) -> None:
    face = len(LAYERS) - 1  # only the package itself stands there
    loose = sorted(m for m in graph if m != "trajopt" and _layer(m) == face)
    assert not loose, "modules in no layer: " + ", ".join(loose)


def test_no_import_cycle(graph: dict[str, set[str]]) -> None:
    """Depth-first search for a back edge; the cycle found is named in the failure."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (cycle := dfs(nxt)) is not None:
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state:
            cycle = dfs(start)
            assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_layers_import_downwards(graph: dict[str, set[str]]) -> None:
    bad = sorted(
        f"{mod} (layer {_layer(mod)}) imports {dep} (layer {_layer(dep)})"
        for mod, deps in graph.items()
        for dep in deps
        if _layer(dep) > _layer(mod)
    )
    assert not bad, "\n".join(bad)


def test_the_layer_rule_can_fail() -> None:
    assert _layer("trajopt.formulations.grid") < _layer("trajopt.solvers.dp")
    assert _layer("trajopt.model.scenario") < _layer("trajopt.motion.vehicles")
    assert _layer("trajopt.compare.explain") > _layer("trajopt.methods.nlp")
    assert _layer("trajopt.util.io") == _layer("trajopt.errors") == 0
    assert _layer("trajopt.cli.commands") == len(LAYERS) - 2
    assert _layer("trajopt") == len(LAYERS) - 1
    assert _layer("trajopt.presets") == len(LAYERS) - 1  # a flat newcomer: caught below


def test_few_flat_modules() -> None:
    flat = sorted(p.stem for p in PACKAGE.glob("*.py") if p.name not in ("__init__.py",))
    assert len(flat) <= MAX_FLAT_MODULES, flat
    assert set(flat) <= {m.removeprefix("trajopt.") for layer in LAYERS for m in layer}, flat


#: What ``import trajopt`` and a DP solve must not load: the heavy backends, and
#: ``scipy.ndimage``, which the paper's grid does not need.
HEAVY = ("cvxpy", "casadi", "dask", "distributed", "matplotlib", "scipy.ndimage")


def _loaded_heavy(code: str) -> list[str]:
    """The lines ``code`` prints, run in a fresh interpreter where ``loaded()`` prints
    which of :data:`HEAVY` are imported at that point."""
    prelude = f"import sys\ndef loaded(): print([m for m in {HEAVY!r} if m in sys.modules])\n"
    run = subprocess.run(
        [sys.executable, "-c", prelude + code], capture_output=True, text=True, check=True
    )
    return run.stdout.strip().split("\n")


def test_import_trajopt_is_light() -> None:
    """``import trajopt``, a DP solve and clearing the caches load none of :data:`HEAVY`."""
    out = _loaded_heavy(
        "import trajopt\nloaded()\ntrajopt.solve(trajopt.make_scenario(seed=0), 'dp')\nloaded()\n"
        "trajopt.clear_caches()\nloaded()\n"
    )
    assert out == ["[]", "[]", "[]"], out


def test_cli_dp_solve_is_light(tmp_path) -> None:
    """The CLI's parser and a DP solve from it load none of :data:`HEAVY` either."""
    out = _loaded_heavy(
        "from trajopt.cli import main\n"
        f"assert main(['solve', '--seed', '3', '--out', {str(tmp_path / 'r.json')!r}]) == 0\n"
        "loaded()\n"
    )
    assert out[-1] == "[]", out[-1]


def test_no_posix_only_module() -> None:
    """File locks go through ``filelock`` (POSIX and Windows): no ``fcntl`` in the package."""
    hits = [
        f"{path.relative_to(PACKAGE.parent)}:{i}"
        for path in sorted(PACKAGE.rglob("*.py"))
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
        if "fcntl" in line
    ]
    assert not hits, "fcntl is POSIX-only; use filelock.FileLock: " + ", ".join(hits)
