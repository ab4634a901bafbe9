"""Every process-wide cache is in one registry with a bound (``trajopt.util.caches``):
the package's source has no cache the registry lacks, ``trajopt.clear_caches()`` empties
them all without changing a number, and every bound holds."""

from __future__ import annotations

import ast
import gc
import importlib
import pkgutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from problems import random_scenario
from tolerances import same_bits

import trajopt
from trajopt.util import caches
from trajopt.util.caches import cache_sizes, cached
from trajopt.util.lru import BuildCache

PACKAGE = Path(trajopt.__file__).resolve().parent
#: The registry's own module builds the stores it registers.
REGISTRY_MODULE = "trajopt.util.caches"
#: functools' caches, which register nothing (use ``trajopt.util.caches.cached``).
FUNCTOOLS_CACHES = frozenset({"lru_cache", "cache"})
#: Calls that make an empty table at module level, a memo table's usual start.
EMPTY_TABLES = frozenset(
    {"dict", "OrderedDict", "defaultdict", "WeakKeyDictionary", "WeakValueDictionary", "set"}
)
#: Module-level tables filled at run time that are not caches, and why.
NOT_CACHES: dict[str, str] = {
    "trajopt.formulations.sca.BUILD_COUNT": "counts the subproblem cache's builds, for tests",
    "trajopt.formulations.sca_ocp.BUILD_COUNT": "counts the OCP subproblem cache's builds",
    "trajopt.studies.cache._held": "the sweep locks this process holds, not values",
    "trajopt.studies.report.AXIS_SECTIONS": "a registry of report sections, filled at import",
    "trajopt.studies.report.STUDY_SECTIONS": "a registry of report sections, filled at import",
}
#: Registered caches whose store is not a BuildCache, each with its own bound test below.
OWN_TABLES = frozenset({"trajopt.solvers.highs_direct._CACHE"})


@dataclass(frozen=True)
class Found:
    """A cache in the source: its module, its name there (None where it has no name a
    module attribute could hold), its line and kind."""

    module: str
    name: str | None
    line: int
    kind: str  # "functools", "cached", "build cache" or "table"


def _callee(node: ast.expr) -> str | None:
    """The name a call or decorator calls (``f`` of ``f(...)``, ``m.f(...)`` or ``@f``)."""
    node = node.func if isinstance(node, ast.Call) else node
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    return None


def _empty_table(value: ast.expr | None) -> bool:
    if isinstance(value, ast.Dict | ast.List | ast.Set):
        return not getattr(value, "keys", getattr(value, "elts", None))
    return (
        isinstance(value, ast.Call)
        and _callee(value) in EMPTY_TABLES
        and (_callee(value) == "defaultdict" or not (value.args or value.keywords))
    )


def scan(source: str, module: str) -> list[Found]:
    """Every cache ``source`` defines: functools caching anywhere, ``@cached`` functions,
    ``BuildCache(`` and ``build_cache(`` calls, and module-level empty tables."""
    tree = ast.parse(source)
    found: list[Found] = []
    assigned: set[int] = set()  # calls that are a module-level assignment's value
    for node in tree.body:
        targets: list[ast.expr] = []
        if isinstance(node, ast.Assign):
            targets, value = node.targets, node.value
        elif isinstance(node, ast.AnnAssign):
            targets, value = [node.target], node.value
        else:
            continue
        names = [t.id for t in targets if isinstance(t, ast.Name)]
        if not names or value is None:
            continue
        if isinstance(value, ast.Call) and _callee(value) in ("BuildCache", "build_cache"):
            found.append(Found(module, names[0], node.lineno, "build cache"))
            assigned.add(id(value))
        elif _empty_table(value):
            found.append(Found(module, names[0], node.lineno, "table"))

    def visit(body: list[ast.stmt], prefix: str) -> None:
        for node in body:
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                if any(_callee(d) == "cached" for d in node.decorator_list):
                    name = None if "<locals>" in prefix else prefix + node.name
                    found.append(Found(module, name, node.lineno, "cached"))
                visit(node.body, f"{prefix}{node.name}.<locals>.")
            elif isinstance(node, ast.ClassDef):
                visit(node.body, f"{prefix}{node.name}.")

    visit(tree.body, "")
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module == "functools":
            hits = [a.name for a in node.names if a.name in FUNCTOOLS_CACHES]
            found += [Found(module, None, node.lineno, "functools") for _ in hits]
        elif (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id == "functools"
            and node.attr in FUNCTOOLS_CACHES
        ):
            found.append(Found(module, None, node.lineno, "functools"))
        elif (
            isinstance(node, ast.Call)
            and _callee(node) in ("BuildCache", "build_cache")
            and id(node) not in assigned
        ):
            found.append(Found(module, None, node.lineno, "build cache"))
    return found


def unregistered(found: list[Found]) -> list[str]:
    """The caches of ``found`` that are not in :data:`CACHES` under ``module.name`` (their
    modules imported), each as one line."""
    bad = []
    for f in found:
        where = f"{f.module}:{f.line} ({f.kind})"
        full = f"{f.module}.{f.name}"
        if f.kind == "functools":
            bad.append(f"{where}: functools caching; use trajopt.util.caches.cached")
            continue
        if f.name is None:
            bad.append(f"{where}: a cache without a module-level name cannot be registered")
            continue
        if full in NOT_CACHES:
            continue
        obj: Any = importlib.import_module(f.module)
        for part in f.name.split("."):
            obj = getattr(obj, part)
        entry = caches.CACHES.get(full)
        if entry is None or entry.store not in (obj, getattr(obj, "cache", None)):
            bad.append(f"{where}: {full} is not registered in trajopt.util.caches.CACHES")
    return bad


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@pytest.fixture(scope="module")
def package_caches() -> list[Found]:
    """Every cache of the package's source, every module imported (so all registered)."""
    for info in pkgutil.walk_packages([str(PACKAGE)], "trajopt."):
        if not info.name.endswith(".__main__"):  # runs the command line
            importlib.import_module(info.name)
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        module = _module_name(path)
        if module != REGISTRY_MODULE:
            found += scan(path.read_text(encoding="utf-8"), module)
    return found


# ---------------------------------------------------------------------- the source scan
def test_every_cache_of_the_source_is_registered(package_caches: list[Found]) -> None:
    assert not unregistered(package_caches), "\n".join(unregistered(package_caches))


def test_the_registry_holds_the_caches_of_the_source_and_no_other(
    package_caches: list[Found],
) -> None:
    named = {f"{f.module}.{f.name}" for f in package_caches if f.name} - set(NOT_CACHES)
    package = {name for name in caches.CACHES if name.startswith("trajopt.")}
    assert package == named
    assert len(package) >= 27  # every layer's caches, from the channel to the studies
    assert set(NOT_CACHES) <= {f"{f.module}.{f.name}" for f in package_caches}, "stale"


def test_the_scan_finds_each_kind_of_unregistered_cache(tmp_path, monkeypatch) -> None:
    source = (
        "import functools, collections\n"
        "from functools import lru_cache\n"
        "from trajopt.util.caches import build_cache, cached\n"
        "from trajopt.util.lru import BuildCache\n"
        "MEMO = {}\n"
        "TABLE: dict[int, int] = collections.OrderedDict()\n"
        "LOOSE = BuildCache(4)\n"
        "KEPT = build_cache(__name__ + '.KEPT', 4, 'a test')\n"
        "@functools.cache\n"
        "def f(x): return x\n"
        "@cached(2, 'a test')\n"
        "def g(x): return x\n"
        "def h():\n"
        "    return BuildCache(2)\n"
    )
    (tmp_path / "cache_scan_probe.py").write_text(source, encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(caches, "CACHES", dict(caches.CACHES))  # the probe's entries go with it
    found = scan(source, "cache_scan_probe")
    kinds = sorted((f.kind, f.name or "") for f in found)
    assert kinds == sorted(
        [("functools", ""), ("functools", ""), ("table", "MEMO"), ("table", "TABLE"),
         ("build cache", "LOOSE"), ("build cache", "KEPT"), ("cached", "g"),
         ("build cache", "")]
    )  # fmt: skip
    bad = unregistered(found)
    assert len(bad) == 6, bad  # two functools lines, MEMO, TABLE, LOOSE, h's BuildCache
    assert not any(".KEPT " in b or ".g " in b for b in bad), bad
    del sys.modules["cache_scan_probe"]


# ------------------------------------------------------------------------- clearing
def _runs(sc: Any) -> list[trajopt.Result]:
    return [trajopt.solve(sc, "dp", "pf", 160.0), trajopt.solve(sc, "ipopt", "pf", 160.0)]


def test_clear_caches_empties_them_all_and_changes_no_number() -> None:
    sc = random_scenario(11, n_mbs=3, n_ue=15)
    first = _runs(sc)
    filled = {name for name, n in cache_sizes().items() if n}
    for name in (
        "trajopt.model.channel.channel_for",
        "trajopt.formulations.waypoints._cached_transcription",
        "trajopt.formulations.surrogates.stage_functions",
        "trajopt.solvers.nlpsol._nlp_solver",
    ):
        assert name in filled, sorted(filled)
    trajopt.clear_caches()
    assert not any(cache_sizes().values()), {k: n for k, n in cache_sizes().items() if n}
    again = _runs(sc)
    assert "trajopt.formulations.waypoints._cached_transcription" in {
        name for name, n in cache_sizes().items() if n
    }  # built again
    for a, b in zip(first, again, strict=True):
        assert a.status == b.status and a.iterations == b.iterations
        assert same_bits(a.objective, b.objective) and same_bits(a.waypoints, b.waypoints)


def test_clear_caches_is_the_public_name() -> None:
    assert "clear_caches" in trajopt.__all__ and trajopt.clear_caches is caches.clear_caches


# --------------------------------------------------------------------------- bounds
def test_every_registered_bound_holds(package_caches: list[Found]) -> None:
    """Each BuildCache filled one past its bound keeps its bound, the oldest key out."""
    stores = {name: e for name, e in caches.CACHES.items() if name.startswith("trajopt.")}
    assert {n for n, e in stores.items() if not isinstance(e.store, BuildCache)} == OWN_TABLES
    for name, entry in stores.items():
        if name in OWN_TABLES:
            continue
        assert entry.store.maxsize == entry.maxsize, name
        entry.clear()
        keys = [("bound test", i) for i in range(entry.maxsize + 1)]
        for key in keys:
            entry.store.get(key, object)
        assert entry.size() == entry.maxsize, name
        assert keys[0] not in entry.store and keys[-1] in entry.store, name
        entry.clear()


def test_the_highs_table_keeps_its_bound(monkeypatch) -> None:
    import cvxpy as cp

    from trajopt.solvers import cvxpy_compiled
    from trajopt.solvers import highs_direct as hd

    monkeypatch.setattr(cvxpy_compiled, "ENABLED", True)
    hd._clear_cache()
    x = cp.Variable()
    problems = [cp.Problem(cp.Minimize(x), [x >= i]) for i in range(hd.CACHE_SIZE + 1)]
    for p in problems:
        assert hd.direct_for(p) is None  # a first sight: recorded, nothing built
    entry = caches.CACHES["trajopt.solvers.highs_direct._CACHE"]
    assert entry.size() == entry.maxsize == hd.CACHE_SIZE
    assert id(problems[0]) not in hd._CACHE and id(problems[-1]) in hd._CACHE
    del p
    problems.clear()  # dead problems leave the table
    gc.collect()
    assert entry.size() == 0


def test_cached_works_as_lru_cache_with_its_bound() -> None:
    calls: list[tuple[Any, ...]] = []

    @cached(2, "a test")
    def square(x: Any, power: int = 2) -> Any:
        calls.append((x, power))
        if x is None:
            raise ValueError("no")
        return x**power

    try:
        assert square(3) == 9 and square(3) == 9 and calls == [(3, 2)]
        assert square(3, power=3) == 27 and square(3, 3) == 27  # three keys so far
        assert len(square.cache) == 2 and (3,) not in square.cache  # the oldest went out
        assert square.cache_info() == (1, 3, 2, 2)  # hits, misses, maxsize, currsize
        with pytest.raises(ValueError):
            square(None)
        with pytest.raises(TypeError):
            square([1])  # unhashable, before the function runs
        assert calls[-1] == (None, 2) and square.__wrapped__(4) == 16
        square.cache_clear()
        assert square.cache_info() == (0, 0, 2, 0)
        assert caches.CACHES[f"{__name__}.{square.__qualname__}"].store is square.cache
    finally:
        caches.CACHES.pop(f"{__name__}.{square.__qualname__}", None)
    with pytest.raises(ValueError, match="maxsize"):
        cached(0, "none")(lambda: None)
    with pytest.raises(ValueError, match="why"):
        cached(1, " ")(lambda: None)
