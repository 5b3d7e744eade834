"""The layers import only downwards (docs/architecture.md): the contract and schema import no
layer, the method no engine or app, the engine no app; a driver never reaches into a plugin
and a plugin into no other plugin; and no module of the project imports itself round a cycle."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCE_ROOTS = [ROOT, ROOT / "drivers", ROOT / "plugins"]

#: urtune's layers, lowest first; a module may import its own layer and those below.
RANK = {"contract": 0, "method": 1, "engine": 2, "app": 3}
#: Packages any driver or plugin may import whole: the core and the shared zenoh wire. Of any
#: other driver's or plugin's package only the top level (its public names) may be imported.
SHARED = {"urtune", "urtune_wire"}


def _module_name(path: Path) -> str:
    base = next(r for r in SOURCE_ROOTS[1:] + SOURCE_ROOTS[:1] if path.is_relative_to(r))
    parts = list(path.relative_to(base).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _project_modules() -> dict[str, Path]:
    out: dict[str, Path] = {}
    for base in SOURCE_ROOTS:
        top = [base / "urtune"] if base == ROOT else sorted(p for p in base.iterdir() if p.is_dir())
        for pkg in top:
            for path in pkg.rglob("*.py"):
                out[_module_name(path)] = path
    return out


MODULES = _project_modules()


def _resolve(importer: str, is_pkg: bool, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    parts = importer.split(".")
    base = parts if is_pkg else parts[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _runtime_nodes(tree: ast.AST) -> list[ast.AST]:
    """Every node but those under `if TYPE_CHECKING:` (forward references for the type
    checker, not imports that run)."""
    out: list[ast.AST] = []
    todo = [tree]
    while todo:
        node = todo.pop()
        out.append(node)
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            todo.extend(node.orelse)
            continue
        todo.extend(ast.iter_child_nodes(node))
    return out


def _imports(name: str) -> set[str]:
    """The project modules `name` imports when it runs, at module level or inside functions."""
    path = MODULES[name]
    is_pkg = path.name == "__init__.py"
    found: set[str] = set()
    for node in _runtime_nodes(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mod = _resolve(name, is_pkg, node)
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in MODULES else mod for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in MODULES:
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


GRAPH = {name: _imports(name) for name in MODULES}


def _layer(module: str) -> str | None:
    """The layer of a module of the core package; None outside it."""
    parts = module.split(".")
    if parts[0] != "urtune":
        return None
    if module == "urtune.__main__":  # `python -m urtune`: the CLI's entry
        return "app"
    if len(parts) > 1 and parts[1] in RANK:
        return parts[1]
    return "contract"


def _violations() -> list[str]:
    bad = []
    for importer, deps in GRAPH.items():
        top = importer.split(".")[0]
        for dep in deps:
            dtop = dep.split(".")[0]
            if _layer(importer) and _layer(dep) and RANK[_layer(dep)] > RANK[_layer(importer)]:
                bad.append(f"{importer} → {dep} (against the layers)")
            elif _layer(importer) and not _layer(dep):
                bad.append(f"{importer} → {dep} (the core imports no driver or plugin)")
            elif top != dtop and dtop not in SHARED and top != "urtune" and dep != dtop:
                bad.append(f"{importer} → {dep} (into another package's internals, not its public top level)")
    return sorted(bad)


def _a_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []

    def visit(v: str) -> list[str] | None:
        state[v] = 1
        path.append(v)
        for w in sorted(graph.get(v, ())):
            if state.get(w) == 1:
                return path[path.index(w):] + [w]
            if w not in state and (found := visit(w)):
                return found
        path.pop()
        state[v] = 2
        return None

    for v in sorted(graph):
        if v not in state and (found := visit(v)):
            return found
    return None


def test_the_graph_sees_the_layers_and_the_packages():
    assert {"urtune.method.kc", "urtune.engine.experiment", "urtune.app.cli", "urtune.results"} <= set(GRAPH)
    assert "urtune.method.pipeline" in GRAPH["urtune.engine.experiment"]
    assert "urtune.method.kc" in GRAPH["urtune.method.pipeline"]
    assert {"urtune_sim", "urtune_mcap.recorder", "urtune_bridge"} <= set(GRAPH)


def test_the_checkers_catch_what_they_look_for():
    assert _a_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _a_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None
    assert _layer("urtune.method.kc") == "method" and _layer("urtune.results") == "contract"
    assert _layer("urtune_sim.driver") is None


def test_no_import_against_the_layers():
    assert _violations() == []


def test_the_method_is_synchronous_and_light():
    for name, path in MODULES.items():
        if _layer(name) == "method":
            deps = {n.names[0].name.split(".")[0] for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Import)}
            deps |= {(n.module or "").split(".")[0] for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.ImportFrom) and not n.level}
            assert not deps & {"anyio", "asyncio", "trio", "socket", "threading"}, (name, deps)
            assert "async def" not in path.read_text(), name


def test_the_schema_and_contract_import_no_layer():
    for name in ("urtune.results", "urtune.messages", "urtune.errors", "urtune.spec", "urtune.inputs"):
        assert {_layer(d) for d in GRAPH[name]} <= {"contract"}, (name, GRAPH[name])
    assert GRAPH["urtune.results"] == set() and GRAPH["urtune.errors"] == set()


def test_no_import_cycles():
    assert _a_cycle(GRAPH) is None
