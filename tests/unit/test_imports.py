"""The package's import graph, from its source with ``ast`` (every import, at module level or inside a
function): no module of qdffdt_bench reaches itself again, and every import points down the layers its folders
are (:data:`LAYERS`). Imports under ``if TYPE_CHECKING:`` are left out:
they never run, so annotations may name a type whose runtime import would close a cycle."""

import ast
from collections.abc import Iterator
from pathlib import Path
from typing import TypeGuard

PKG = Path(__file__).resolve().parents[2] / "qdffdt_bench"


def module_name(path: Path) -> str:
    parts = path.relative_to(PKG.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def is_type_checking(node: ast.AST) -> TypeGuard[ast.If]:
    """``if TYPE_CHECKING:`` or ``if typing.TYPE_CHECKING:``"""
    if not isinstance(node, ast.If):
        return False
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def runtime_nodes(tree: ast.AST) -> Iterator[ast.AST]:
    """Every node of ``tree`` but those inside an ``if TYPE_CHECKING:`` block's body (its ``else`` still runs)."""
    todo: list[ast.AST] = [tree]
    while todo:
        node = todo.pop()
        yield node
        if is_type_checking(node):
            todo.extend(node.orelse)
            todo.append(node.test)
        else:
            todo.extend(ast.iter_child_nodes(node))


def import_graph() -> dict[str, set[str]]:
    modules = {module_name(p): p for p in PKG.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for m, path in modules.items():
        package = m if path.name == "__init__.py" else m.rpartition(".")[0]
        for node in runtime_nodes(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([base] if base else []))
                targets = [f"{base}.{a.name}" for a in node.names] + [base]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            named = [t for t in targets[:-1] if t in modules and t != m]  # `from . import a, b`: modules a, b
            graph[m].update(named or ([targets[-1]] if targets[-1] in modules and targets[-1] != m else []))
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    found, state, stack = [], {}, []

    def visit(m: str) -> None:
        state[m] = "open"
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == "open":
                found.append(stack[stack.index(n):] + [n])
            elif n not in state:
                visit(n)
        stack.pop()
        state[m] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m)
    return found


def test_the_graph_is_read_from_the_source():
    g = import_graph()
    assert "qdffdt_bench.util.plots" in g["qdffdt_bench.run.trainer"]
    assert "qdffdt_bench.run.trainer" in g["qdffdt_bench.run.api"]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]  # the finder finds one


def test_type_checking_imports_are_left_out():
    tree = ast.parse("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import a\nelse:\n    import b\n"
                     "def f():\n    import c\n")
    names = {a.name for n in runtime_nodes(tree) if isinstance(n, ast.Import) for a in n.names}
    assert names == {"b", "c"}


def test_no_import_cycle_in_the_package():
    assert cycles(import_graph()) == []


ROOT = PKG.parent
PLUGIN_SOURCES = [ROOT / "plugins", ROOT / "examples", ROOT / "tests" / "chain_plugin"]
FRONT_DOORS = {"qdffdt_bench.plugin", "qdffdt_bench"}  # the plugin surface, and the top-level API (load, train)


def core_imports(path: Path) -> Iterator[tuple[int, str]]:
    """(line, module) of every import of the core in ``path``, whatever its form."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and \
                node.module.split(".")[0] == "qdffdt_bench":
            yield node.lineno, node.module
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "qdffdt_bench":
                    yield node.lineno, alias.name


def test_plugins_use_the_front_door_only():
    """Issue 46, item 1: plugins, the corridor example and the chain test plugin import the core through
    ``qdffdt_bench.plugin`` (and the top-level API) and nothing else, so docs/plugins.md's list is the contract."""
    files = [f for d in PLUGIN_SOURCES for f in d.rglob("*.py")]
    assert len(files) > 30  # the tree is where this test thinks it is
    stray = [f"{f.relative_to(ROOT)}:{line}: {mod}" for f in files for line, mod in core_imports(f)
             if mod not in FRONT_DOORS]
    assert not stray, "\n".join(stray)


def test_the_front_door_names_only_what_it_holds():
    import qdffdt_bench.plugin as door

    assert all(hasattr(door, name) for name in door.__all__)
    used = {alias.name for f in (g for d in PLUGIN_SOURCES for g in d.rglob("*.py"))
            for node in ast.walk(ast.parse(f.read_text()))
            if isinstance(node, ast.ImportFrom) and node.module == "qdffdt_bench.plugin" for alias in node.names}
    assert used <= set(door.__all__)


# The package's folders are its layers, ground floor first; a module may import its own layer and those below.
# The modules at the package's root (the CLI, the plugins' front door, the conformance check, the package's
# lazy API) are the top floor.
LAYERS = ("util", "specs", "store", "data", "contract", "nn", "algo", "run", "report")


def layer(module: str) -> int:
    parts = module.split(".")
    if len(parts) > 2 or (len(parts) == 2 and parts[1] in LAYERS):
        return LAYERS.index(parts[1])
    return len(LAYERS)  # qdffdt_bench itself, cli, plugin, testing


def test_every_import_points_down_the_layers():
    g = import_graph()
    folders = {m.split(".")[1] for m in g if len(m.split(".")) > 2 or (PKG / m.split(".")[-1]).is_dir()}
    assert folders <= set(LAYERS), f"folders that are not layers: {folders - set(LAYERS)}"
    up = sorted(f"{m} -> {t}" for m, ts in g.items() for t in ts if layer(t) > layer(m))
    assert up == []


def test_the_layer_check_sees_an_arrow_up():
    assert layer("qdffdt_bench.util.files") < layer("qdffdt_bench.store.runs") < layer("qdffdt_bench.run.api")
    assert layer("qdffdt_bench.cli") == len(LAYERS)
