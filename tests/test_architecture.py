"""The package layout stays layered: no import cycle between fly360's packages, deferred imports included."""

import ast
from pathlib import Path

import fly360

ROOT = Path(fly360.__file__).parent


def _unit(parts: tuple[str, ...]) -> str:
    """The package a module belongs to: ``fly360.sim.state`` -> ``sim``, ``fly360.control`` -> ``control``."""
    return parts[1] if len(parts) > 1 else "fly360"


def package_imports() -> dict[tuple[str, str], list[str]]:
    """``(from package, to package) -> ["module:line", ...]`` for every fly360 import in every module, at any
    depth of the code (imports inside functions count)."""
    units = {p.stem for p in ROOT.glob("*.py")} | {p.name for p in ROOT.iterdir() if (p / "__init__.py").exists()}
    edges: dict[tuple[str, str], list[str]] = {}
    for path in ROOT.rglob("*.py"):
        parts = ("fly360", *path.relative_to(ROOT).with_suffix("").parts)
        source = _unit(parts) if parts[-1] != "__init__" or len(parts) > 2 else "fly360"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                targets = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            for target in targets:
                bits = target.split(".")
                if bits[0] == "fly360" and len(bits) > 1 and bits[1] in units and bits[1] != source:
                    edges.setdefault((source, bits[1]), []).append(f"{'.'.join(parts)}:{node.lineno}")
    return edges


def cycles(edges: dict[tuple[str, str], list[str]]) -> list[list[str]]:
    """Strongly connected groups of more than one package (Tarjan)."""
    graph: dict[str, set[str]] = {}
    for a, b in edges:
        graph.setdefault(a, set()).add(b)
        graph.setdefault(b, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_cycle_finder_finds_a_planted_cycle():
    edges = {("a", "b"): ["x"], ("b", "c"): ["y"], ("c", "a"): ["z"], ("c", "d"): ["w"]}
    assert cycles(edges) == [["a", "b", "c"]]
    assert cycles({("a", "b"): ["x"], ("b", "c"): ["y"]}) == []


def test_no_import_cycle_between_packages():
    edges = package_imports()
    assert ("tasks", "sim") in edges  # the walk sees real imports
    found = cycles(edges)
    detail = [f"{a} -> {b}: {', '.join(where[:3])}" for group in found for (a, b), where in edges.items()
              if a in group and b in group]  # fmt: skip
    assert not found, "import cycles between packages:\n" + "\n".join(detail)
