"""The package's shape: no import cycle, no function over 200 lines, no public signature over 15 parameters."""

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "mitsuba_btf"
MAX_LINES = 200
MAX_PARAMS = 15


def _modules():
    for f in sorted(PKG.rglob("*.py")):
        rel = f.relative_to(PKG.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        yield ".".join(parts), f, ast.parse(f.read_text())


def _imports(name: str, tree: ast.Module, is_pkg: bool) -> set:
    """Package modules ``name`` imports at module level (imports inside functions are deferred)."""
    out = set()
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    for node in tree.body:
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("mitsuba_btf")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                mod = ".".join(base[:len(base) - node.level + 1] + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.startswith("mitsuba_btf"):
                out.add(mod)
                out |= {f"{mod}.{a.name}" for a in node.names}
    return out


def test_no_import_cycle():
    mods = {n: (f, t) for n, f, t in _modules()}
    graph = {n: {m for m in _imports(n, t, f.name == "__init__.py") if m in mods and m != n} for n, (f, t) in mods.items()}
    # A package importing its own submodules is how packages re-export; a cycle is anything else.
    graph = {n: {m for m in e if not m.startswith(n + ".")} for n, e in graph.items()}
    state, stack = {}, []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in graph[n]:
            if state.get(m) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(m):] + [m]))
            if m not in state:
                visit(m)
        stack.pop()
        state[n] = 2
    for n in graph:
        if n not in state:
            visit(n)


def test_functions_are_short_and_public_signatures_small():
    long, wide = [], []
    for name, f, tree in _modules():
        for node in ast.walk(tree):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            lines = node.end_lineno - node.lineno + 1
            if lines > MAX_LINES:
                long.append(f"{name}.{node.name}: {lines} lines")
            a = node.args
            n = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + (a.vararg is not None) + (a.kwarg is not None)
            if a.args and a.args[0].arg in ("self", "cls"):
                n -= 1
            if n > MAX_PARAMS and not node.name.startswith("_"):
                wide.append(f"{name}.{node.name}: {n} parameters")
    assert not long and not wide, long + wide
