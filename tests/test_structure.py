"""The package's shape: layers that point down, modules of one job.

Parsed with ``ast``, so nothing is imported. An import counts when it runs
at import time: at module level, including inside ``if``/``try`` blocks
there, but not inside a function body or under ``if TYPE_CHECKING``.
"""
from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "himalaya_shaderc"
MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 80

# What is still over the limits while issue #18 splits it; each entry goes
# when its module is cut, and an entry that no longer offends fails the test.
KNOWN_CYCLES: list[list[str]] = []
KNOWN_LONG_MODULES: set[str] = set()
KNOWN_LONG_FUNCTIONS: set[str] = set()


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))
            if "native" not in p.relative_to(PACKAGE).parts}


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or \
        (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _top_level(body: list[ast.stmt]) -> list[ast.stmt]:
    """The statements that run when the module is imported."""
    out: list[ast.stmt] = []
    for node in body:
        if isinstance(node, ast.If):
            if not _is_type_checking(node.test):
                out += _top_level(node.body)
            out += _top_level(node.orelse)
        elif isinstance(node, ast.Try):
            out += _top_level(node.body)
            for h in node.handlers:
                out += _top_level(h.body)
            out += _top_level(node.orelse) + _top_level(node.finalbody)
        elif isinstance(node, (ast.With,)):
            out += _top_level(node.body)
        else:
            out.append(node)
    return out


def import_time_edges(name: str, path: Path, known: set[str]) -> set[str]:
    """The package modules ``name`` imports when it is imported. ``from . import x``
    counts as an import of ``x`` when ``x`` is a module, else of the package."""
    is_package = path.name == "__init__.py"
    package = name if is_package else name.rpartition(".")[0]
    edges: set[str] = set()
    for node in _top_level(ast.parse(path.read_text(), str(path)).body):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for a in node.names:
                sub = f"{mod}.{a.name}"
                targets.append(sub if sub in known else mod)
        for t in targets:
            # importing a.b.c imports a and a.b first
            parts = t.split(".")
            for i in range(1, len(parts) + 1):
                m = ".".join(parts[:i])
                if m in known and m != name:
                    edges.add(m)
    return edges


def graph() -> dict[str, set[str]]:
    mods = modules()
    known = set(mods)
    return {n: import_time_edges(n, p, known) for n, p in mods.items()}


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(g.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_the_cycle_finder_finds_a_cycle_through_a_package_init() -> None:
    g = {"p": {"p.a"}, "p.a": {"p.b"}, "p.b": {"p"}, "q": {"p"}}
    assert cycles(g) == [["p", "p.a", "p.b"]]


def test_relative_import_of_a_module_from_a_package_init_is_an_edge_to_the_module(tmp_path: Path) -> None:
    f = tmp_path / "__init__.py"
    f.write_text("from . import a\nfrom .b import thing\nif TYPE_CHECKING:\n    from . import c\n"
                 "def f():\n    from . import d\n")
    known = {"himalaya_shaderc.x", "himalaya_shaderc.x.a", "himalaya_shaderc.x.b",
             "himalaya_shaderc.x.c", "himalaya_shaderc.x.d", "himalaya_shaderc"}
    assert import_time_edges("himalaya_shaderc.x", f, known) == {
        "himalaya_shaderc", "himalaya_shaderc.x.a", "himalaya_shaderc.x.b"}


def test_no_import_time_cycle() -> None:
    assert sorted(cycles(graph())) == sorted(KNOWN_CYCLES)


def test_nothing_below_the_cli_imports_it() -> None:
    """Only the CLI and the server above it may import ``cli``, at any time
    (function-level imports included)."""
    mods = modules()
    bad = []
    for name, path in mods.items():
        if name.startswith(("himalaya_shaderc.cli", "himalaya_shaderc.server")) or \
                name in ("himalaya_shaderc.__main__",):
            continue
        tree = ast.parse(path.read_text())
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(tree):
            mod = None
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = base[:len(base) - (node.level - 1)]
                    mod = ".".join(base + ([node.module] if node.module else []))
                    if not node.module:
                        for a in node.names:
                            if f"{mod}.{a.name}" == "himalaya_shaderc.cli":
                                bad.append(f"{name}:{node.lineno}")
                else:
                    mod = node.module
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.startswith("himalaya_shaderc.cli"):
                        bad.append(f"{name}:{node.lineno}")
            if mod and (mod == "himalaya_shaderc.cli" or mod.startswith("himalaya_shaderc.cli.")):
                bad.append(f"{name}:{node.lineno}")
    assert bad == []


def test_no_module_over_400_lines() -> None:
    long = {n: len(p.read_text().splitlines()) for n, p in modules().items()}
    assert {n for n, k in long.items() if k > MAX_MODULE_LINES} == KNOWN_LONG_MODULES


def test_no_function_over_80_lines() -> None:
    long = {}
    for name, path in modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1   # type: ignore[operator]
                if n > MAX_FUNCTION_LINES:
                    long[f"{name}.{node.name}"] = n
    assert set(long) == KNOWN_LONG_FUNCTIONS
