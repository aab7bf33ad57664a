"""No import circle inside processing/model/: no module imports (at its top or lazily inside a
function) another that imports it back, directly or through others (issue 21)."""

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[3] / "processing" / "model"


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level == 1:
                base = "processing.model" + (f".{node.module}" if node.module else "")
            elif node.level == 0 and node.module:
                base = node.module
            else:
                continue
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


def test_no_import_circle_in_processing_model():
    mods = {f"processing.model.{p.stem}": p for p in PKG.glob("*.py") if p.stem != "__init__"}
    graph = {m: {i for i in _imports(p) if i in mods and i != m} for m, p in mods.items()}
    assert graph["processing.model.matrices"]  # the parse sees the imports

    def cycle_from(start):
        stack = [(start, [start])]
        while stack:
            node, path = stack.pop()
            for nxt in graph[node]:
                if nxt == start:
                    return path + [start]
                if nxt not in path:
                    stack.append((nxt, path + [nxt]))
        return None

    cycles = [c for m in mods if (c := cycle_from(m))]
    assert not cycles, " ; ".join(" -> ".join(x.rsplit(".", 1)[1] for x in c) for c in cycles)
