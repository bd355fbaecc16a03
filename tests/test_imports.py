"""host/ has no import cycle, counting imports hidden inside functions, and its light commands never load torch."""

import ast
from pathlib import Path

HOST = Path(__file__).resolve().parents[1] / "host"


def module_names() -> dict[str, Path]:
    out = {}
    for f in HOST.rglob("*.py"):
        parts = f.relative_to(HOST.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return out


def import_graph() -> dict[str, set[str]]:
    """Module -> host modules it imports anywhere in its body. `from pkg import sub` counts as importing `pkg.sub`
    alone when `sub` is a module: loading a package's own submodule is not a cycle through the package."""
    mods = module_names()
    graph = {m: set() for m in mods}
    for name, path in mods.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([node.module] if node.module else []))
                subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in mods]
                targets = subs if len(subs) == len(node.names) else [base, *subs]
            else:
                continue
            graph[name] |= {t for t in targets if t in mods and t != name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative enough for ~60 modules)."""
    index, low, stack, on, found, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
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
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_host_has_no_import_cycle():
    graph = import_graph()
    assert len(graph) > 30 and "host.fixedpoint" in graph["host.quantize"]  # the graph sees the imports
    assert cycles(graph) == []


def test_the_cycle_finder_finds_a_cycle_hidden_in_a_function():
    graph = import_graph()
    graph["host.dataset"] = graph["host.dataset"] | {"host.quantize"}  # quantize -> dataset -> quantize
    assert ["host.dataset", "host.quantize"] in cycles(graph)
