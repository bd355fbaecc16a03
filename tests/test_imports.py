"""host/ has no import cycle, counting imports hidden inside functions, and its imports flow one way through the stages
(that the light commands never load torch is checked in tests/test_cli.py)."""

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
    assert len(graph) > 30 and "host.fixedpoint.spec" in graph["host.fixedpoint.quantize"]  # the graph sees the imports
    assert cycles(graph) == []


def test_the_cycle_finder_finds_a_cycle_hidden_in_a_function():
    graph = import_graph()
    graph["host.learn.dataset"] = graph["host.learn.dataset"] | {"host.fixedpoint.quantize"}  # quantize -> dataset -> quantize
    assert any({"host.learn.dataset", "host.fixedpoint.quantize"} <= set(c) for c in cycles(graph))


# host/'s stages, lowest first: a module may import its own stage and the stages before it, never one after it.
# docs/development.md draws the same picture; a new subpackage has to be placed here before it can be imported.
LAYERS = ["host._extras", "host._checkout", "host.limits", "host.plant", "host.sim", "host.data", "host.learn", "host.fixedpoint",
          "host.protocol", "host.firmware", "host.board", "host.bench", "host.interop", "host.cluster",
          "host.experiments", "host.cli", "host.__main__"]


def layer_of(module: str) -> int:
    if module == "host":
        return -1  # the package's own __init__ holds only the version
    for i, prefix in enumerate(LAYERS):
        if module == prefix or module.startswith(prefix + "."):
            return i
    raise AssertionError(f"{module} belongs to no stage in LAYERS")


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    return sorted(f"{a} -> {b}" for a, bs in graph.items() for b in bs if layer_of(b) > layer_of(a))


def test_imports_flow_one_way_through_the_stages():
    graph = import_graph()
    assert {m.split(".")[1] for m in graph if m.count(".")} >= {"plant", "sim", "data", "learn", "fixedpoint",
                                                                "protocol", "firmware", "board", "experiments"}
    assert upward_imports(graph) == []


def test_an_upward_import_is_caught():
    graph = import_graph()
    graph["host.data.collect"] = graph["host.data.collect"] | {"host.learn.train"}  # data must not know training
    assert upward_imports(graph) == ["host.data.collect -> host.learn.train"]
