"""The package's layout: imports flow one way between canmon's modules, the library never depends on
its command line, torch stays under canmon/train/ and onnxruntime in the classifier module.

The graph is read from the sources (every ``import`` statement, those inside functions too), so a
lazy import that closes a cycle counts; imports under ``if TYPE_CHECKING:`` are for the type checker
only and are left out.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "canmon"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _type_checking_only(tree: ast.Module) -> set[int]:
    """ids of the import nodes under ``if TYPE_CHECKING:``."""
    out: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            out |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    return out


def imported_names(path: Path) -> set[str]:
    """Every module name an import statement of ``path`` names (``from a import b`` names a and a.b)."""
    tree = ast.parse(path.read_text())
    skip = _type_checking_only(tree)
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            out.add(module)
            out |= {f"{module}.{a.name}" for a in node.names}
    return out


def canmon_imports(path: Path) -> set[str]:
    """The canmon modules ``path`` imports (a name resolved to the longest module it falls in)."""
    own = _module_name(path)
    out = set()
    for name in imported_names(path):
        while name and name not in MODULES:
            name = name.rpartition(".")[0]
        if name and name != own:
            out.add(name)
    return out


GRAPH = {name: canmon_imports(path) for name, path in MODULES.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_graph_is_read_from_every_module() -> None:
    # the test would pass on an empty graph: check that it sees the stages and their links
    assert {"canmon.monitor.core", "canmon.bus.codec", "canmon.sim.emulator", "canmon.cli"} <= set(GRAPH)
    assert "canmon.monitor.intake" in GRAPH["canmon.monitor.core"]
    assert "canmon.bus.codec" in GRAPH["canmon.sim.emulator"]


def test_imports_between_canmon_modules_have_no_cycle() -> None:
    assert _cycles(GRAPH) == []


def test_the_cycle_finder_finds_a_cycle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_only_the_command_line_imports_the_command_line() -> None:
    users = sorted(m for m, deps in GRAPH.items()
                   if any(d == "canmon.cli" or d.startswith("canmon.cli.") for d in deps)
                   and not (m == "canmon.cli" or m.startswith("canmon.cli.") or m == "canmon.__main__"))
    assert users == []


@pytest.mark.parametrize(("library", "allowed"), [
    ("torch", ("canmon.train",)),
    ("onnxruntime", ("canmon.classifier", "canmon.train")),
])
def test_heavy_libraries_stay_where_they_belong(library: str, allowed: tuple[str, ...]) -> None:
    users = sorted(m for m, p in MODULES.items()
                   if any(n == library or n.startswith(library + ".") for n in imported_names(p))
                   and not any(m == a or m.startswith(a + ".") for a in allowed))
    assert users == []
