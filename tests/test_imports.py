"""The import graph of emfac/ and envs/perimeter_defense/ is a DAG: no module imports, at any
depth of its code, a module that imports it back (read with ast, nothing is imported)."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = {"emfac": ROOT / "emfac", "perimeter_defense": ROOT / "envs" / "perimeter_defense"}


def _modules() -> dict[str, Path]:
    out = {}
    for name, base in PACKAGES.items():
        for path in base.rglob("*.py"):
            parts = [name, *path.relative_to(base).with_suffix("").parts]
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def import_graph() -> dict[str, set[str]]:
    """module -> the project's modules it imports (function-level imports included)."""
    modules = _modules()

    def known(name: str) -> str | None:  # the longest prefix that is a module
        parts = name.split(".")
        while parts and ".".join(parts) not in modules:
            parts.pop()
        return ".".join(parts) or None

    graph = {}
    for mod, path in modules.items():
        package = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
        targets = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(package[:len(package) - node.level + 1] + ([base] if base else []))
                targets.update([base, *(f"{base}.{a.name}" for a in node.names)])
        graph[mod] = {t for t in map(known, targets) if t and t != mod}
    return graph


def test_the_imports_have_no_circle():
    graph = import_graph()
    done, stack, circles = set(), [], []

    def visit(mod):
        if mod in stack:
            circles.append(" -> ".join([*stack[stack.index(mod):], mod]))
            return
        if mod in done:
            return
        stack.append(mod)
        for other in sorted(graph[mod]):
            visit(other)
        stack.pop()
        done.add(mod)

    for mod in sorted(graph):
        visit(mod)
    assert len(graph) > 40 and not circles, circles
