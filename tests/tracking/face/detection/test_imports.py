"""The detection package imports one way: no module imports another that (directly or not)
imports it back, not even lazily inside a function."""

from __future__ import annotations

import ast
from pathlib import Path

import tracking.face.detection as detection

PACKAGE = "tracking.face.detection"


def _imports(path: Path) -> set[str]:
    """The modules of the package that ``path`` imports anywhere (top level or inside functions)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.ImportFrom):  # relative imports: resolve against the package
            base = PACKAGE.rsplit(".", node.level - 1)[0] if node.level > 1 else PACKAGE
            mod = f"{base}.{node.module}" if node.module else base
            names = [mod] + [f"{mod}.{a.name}" for a in node.names]
        else:
            continue
        for n in names:
            parts = n.split(".")
            if n.startswith(PACKAGE + ".") and len(parts) == 4:
                out.add(parts[3])
    return out


def _graph() -> dict[str, set[str]]:
    root = Path(detection.__file__).parent
    mods = {p.stem: p for p in root.glob("*.py") if p.stem != "__init__"}
    return {m: {d for d in _imports(p) if d in mods and d != m} for m, p in mods.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of the graph as a list of modules (the first again at the end), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                return stack[stack.index(d):] + [d]
            if d not in state:
                found = visit(d)
                if found:
                    return found
        state[m] = 2
        stack.pop()
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def test_detection_package_has_no_import_cycle():
    graph = _graph()
    assert {"eigenfaces", "modelfile", "detect", "train", "verifier"} <= set(graph)
    cycle = _cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_model_type_knows_nothing_of_files_or_training():
    graph = _graph()
    for m in ("eigenfaces", "verifier", "facespace", "pixels"):
        assert not graph[m] & {"modelfile", "train", "verifier_training", "training_data", "detect"}, (m, graph[m])


def test_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None
