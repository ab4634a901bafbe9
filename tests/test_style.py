"""The methods' pipelines read as named steps: no function of ``trajopt/methods/`` has a body
of more than :data:`MAX_BODY_LINES` lines (its docstring aside), read from the source with
``ast``."""

from __future__ import annotations

import ast

from problems import REPO_ROOT

METHODS = REPO_ROOT / "trajopt" / "methods"
#: Longest function body [lines], docstring aside: a step reads on one screen.
MAX_BODY_LINES = 60
#: ``path:function`` allowed over the limit: none.
EXEMPT: set[str] = set()


def long_functions(source: str, max_lines: int = MAX_BODY_LINES) -> list[tuple[str, int]]:
    """``(name, body lines)`` of every function in ``source`` whose body, from its first
    statement after the docstring to the end of its last, is longer than ``max_lines``;
    methods and nested functions named ``Outer.inner``."""
    out: list[tuple[str, int]] = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                name = f"{prefix}{child.name}"
                if not isinstance(child, ast.ClassDef):
                    body = child.body[1:] if ast.get_docstring(child) is not None else child.body
                    n = body[-1].end_lineno - body[0].lineno + 1 if body else 0
                    if n > max_lines:
                        out.append((name, n))
                visit(child, f"{name}.")
            else:
                visit(child, prefix)

    visit(ast.parse(source), "")
    return out


def test_no_function_of_the_methods_is_over_the_limit() -> None:
    found = [
        f"{rel}:{name} has a body of {n} lines (> {MAX_BODY_LINES})"
        for path in sorted(METHODS.glob("*.py"))
        for rel in [f"trajopt/methods/{path.name}"]
        for name, n in long_functions(path.read_text(encoding="utf-8"))
        if f"{rel}:{name}" not in EXEMPT
    ]
    assert not found, "functions to split into named steps:\n" + "\n".join(found)


def _function(n_lines: int, *, indent: str = "") -> str:
    """The source of ``f``: a two-line docstring and a body of ``n_lines`` statements."""
    body = "".join(f"{indent}    x{i} = {i}\n" for i in range(n_lines))
    return f'{indent}def f():\n{indent}    """A docstring\n{indent}    of two lines."""\n{body}'


def test_the_check_counts_the_body_without_the_docstring() -> None:
    assert long_functions(_function(60)) == []
    assert long_functions(_function(61)) == [("f", 61)]
    # methods and nested functions are checked too, named by where they are
    method = "class C:\n" + _function(61, indent="    ")
    assert long_functions(method) == [("C.f", 61)]
    nested = "def g():\n" + _function(62, indent="    ")  # g's body: f's 3 lines and 62
    assert long_functions(nested) == [("g", 65), ("g.f", 62)]


def test_the_exemptions_name_functions_that_exist() -> None:
    for entry in EXEMPT:
        rel, name = entry.split(":")
        tree = ast.parse((REPO_ROOT / rel).read_text(encoding="utf-8"))
        assert any(isinstance(node, ast.FunctionDef) and node.name == name for node in tree.body), (
            entry
        )
