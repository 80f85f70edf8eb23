"""The package's layers, written once: each may import only from its own layer and those
below it, and no module takes part in an import circle. Every import counts, function-level
ones too (they are edges all the same, only taken later)."""

import ast
from pathlib import Path

import cdmp

# lowest first; a name is a top-level module or package of cdmp
LAYERS = [
    ["types"],
    ["io", "cluster"],
    ["geometry"],
    ["robots"],
    ["experts"],
    ["scenes", "importers"],
    ["data"],
    ["models", "diffusion", "training"],
    ["planning"],  # the planner protocol, options, checkpoints: imports no planner
    ["learned"],  # what every learned planner shares
    ["cascade"],
    ["baselines"],
    ["planners"],  # the registry: the one module that imports the planners
    ["evaluation"],
    ["api"],  # cdmp from Python
    ["cli"],
]
ROOT = Path(cdmp.__file__).parent


def _modules() -> dict[str, Path]:
    out = {}
    for f in ROOT.rglob("*.py"):
        parts = ("cdmp",) + f.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The cdmp modules that ``name`` imports anywhere in its file."""
    is_pkg = path.name == "__init__.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".")[: len(name.split(".")) - node.level + is_pkg]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [
                f"{mod}.{a.name}" if f"{mod}.{a.name}" in modules else mod for a in node.names
            ]
        for t in targets:
            while t and t not in modules and "." in t:
                t = t.rsplit(".", 1)[0]
            if t in modules and t != name:
                found.add(t)
    return found


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    return {m: _imports(m, f, mods) for m, f in mods.items()}


def _layer(module: str) -> int | None:
    parts = module.split(".")
    if len(parts) == 1 or parts[1] == "__main__":
        return None  # the package itself (its version) and `python -m cdmp`: free for all
    for i, names in enumerate(LAYERS):
        if parts[1] in names:
            return i
    raise AssertionError(f"{module} is on no layer: add it to LAYERS in tests/test_layers.py")


def test_every_module_is_on_a_layer():
    for m in _graph():
        _layer(m)


def test_no_lower_layer_imports_a_higher_one():
    bad = []
    for m, deps in _graph().items():
        lm = _layer(m)
        for d in deps:
            ld = _layer(d)
            if lm is not None and ld is not None and ld > lm:
                bad.append(f"{m} (layer {LAYERS[lm]}) imports {d} (layer {LAYERS[ld]})")
    assert not bad, "back edges:\n" + "\n".join(sorted(bad))


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_circles():
    assert _cycles(_graph()) == []


def test_the_checks_see_what_they_must():
    """The finder is not blind: it sees a function-level import, and a made-up circle and
    back edge are caught."""
    g = _graph()
    assert "cdmp.cascade.planner" in g["cdmp.planners"]  # imported inside a function
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _layer("cdmp.cli") > _layer("cdmp.planners") > _layer("cdmp.cascade.planner")
    assert _layer("cdmp.planning") < _layer("cdmp.cascade.model")
