"""The import graph of ``src/rosa``: no circles between modules, and no import up the layers of the data flow.

Read statically with :mod:`ast`, so a module that is only imported inside a function (an optional extra, a heavy
dependency the CLI must not load at startup) still counts: hiding an import in a function hides no dependency.
An import under ``if TYPE_CHECKING:`` never runs (annotations are strings here), so it is no edge. An import of
``rosa.a.b`` also runs the ``__init__`` of ``rosa`` and ``rosa.a``; those are not counted as edges, else every module
would depend on every package front above it.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parent.parent / "src"

# The layers, lowest first: a module may import its own layer and the ones below it, never one above.
# Keyed by the first name under ``rosa`` ("core" for rosa.core, "train" for rosa.train.loop); "rosa" is the
# package itself. Each row says why it sits where it does.
LAYERS: tuple[tuple[frozenset[str], str], ...] = (
    (
        frozenset({"rosa", "core", "atomic", "faults", "provenance", "progress", "processes", "cycles"}),
        "foundations: types, atomic writes, fault points, provenance, progress, processes, loop detection",
    ),
    (frozenset({"plot", "video"}), "drawing: the shared colours and frame annotation, no robotics"),
    (frozenset({"sim"}), "the simulator: tasks, scenes, the robot, the Gymnasium envs"),
    (
        frozenset({"tokenizer"}),
        "pose <-> bins over Bounds, pure arithmetic that data export and models share",
    ),
    (frozenset({"data"}), "datasets: collection from sim, the store, mixing, the Bounds rule, export"),
    (frozenset({"model"}), "the VLA and Image-BC: building, processors, checkpoints"),
    (
        frozenset({"policy"}),
        "a model's inference face: training's validation and evaluation both decode through it",
    ),
    (frozenset({"pretrain"}), "the VQA pretraining stage before the policy is trained"),
    (frozenset({"train"}), "the training loop, which may run pretraining's phases first"),
    (frozenset({"evaluate"}), "closed-loop rollouts of a trained policy in sim"),
    (frozenset({"experiments"}), "the paper's studies: train, evaluate and report"),
    (
        frozenset({"serve", "robots", "client"}),
        "deployment: the policy server, its client, real and sim robots",
    ),
    (frozenset({"cli"}), "the command line over everything"),
    # A __main__ module only starts the CLI (rosa.train.__main__ runs it through runpy: no import edge at all).
    (frozenset({"__main__"}), "entry points"),
)

# Imports that break the rule today, each named with its reason, in files other work is changing right now.
# (importer, imported) -> why; the test fails if one of them is no longer in the graph, so it is removed here.
KNOWN_UPWARD: Mapping[tuple[str, str], str] = {}
KNOWN_CIRCLES: Mapping[frozenset[str], str] = {}


def module_files(src: Path = SRC) -> dict[str, Path]:
    """Every module under ``src/rosa`` by dotted name (a package by its own name, for its ``__init__.py``)."""
    out = {}
    for path in sorted((src / "rosa").rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"
    )


def _imports(name: str, path: Path) -> tuple[list[tuple[str, str | None]], list[tuple[str, str | None]]]:
    """``(module, imported name or None)`` pairs that run (at the top or inside functions), and the ones that
    only type checkers read (under ``if TYPE_CHECKING:``). ``importlib.import_module("literal")`` counts too."""
    run: list[tuple[str, str | None]] = []
    typing_only: list[tuple[str, str | None]] = []
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]

    def visit(node: ast.AST, out: list[tuple[str, str | None]]) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for c in child.body:
                    visit_node(c, typing_only)
                for c in child.orelse:
                    visit_node(c, out)
            else:
                visit_node(child, out)

    def visit_node(node: ast.AST, out: list[tuple[str, str | None]]) -> None:
        if isinstance(node, ast.Import):
            out.extend((a.name, None) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = package.split(".")
                pkg = pkg[: len(pkg) - node.level + 1]
                base = ".".join([*pkg, base] if base else pkg)
            out.extend((base, a.name) for a in node.names)
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            out.append((node.args[0].value, None))
        visit(node, out)

    visit(ast.parse(path.read_text(), str(path)), run)
    return run, typing_only


def _lazy_exports(
    path: Path, package: str, typing_only: list[tuple[str, str | None]]
) -> dict[str, str] | None:
    """For a package ``__init__`` that re-exports lazily through ``__getattr__``: which submodule each name comes
    from (its ``if TYPE_CHECKING:`` imports, or a ``{name: "module"}`` table); None for any other module."""
    tree = ast.parse(path.read_text(), str(path))
    if not any(isinstance(n, ast.FunctionDef) and n.name == "__getattr__" for n in tree.body):
        return None
    out = {n: m for m, n in typing_only if n is not None}
    for node in tree.body:
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Dict):
            try:
                table = ast.literal_eval(node.value)
            except ValueError:
                continue
            for n, m in table.items():
                if isinstance(n, str) and isinstance(m, str):
                    out.setdefault(n, m if "." in m else f"{package}.{m}")
    return out


def import_graph(src: Path = SRC) -> dict[str, set[str]]:
    """Module -> the rosa modules it imports.

    ``from P import x`` is an edge to ``P.x`` where that is a module, else to ``P``. A package ``__init__`` that
    re-exports lazily through ``__getattr__`` loads nothing when it is imported, only when a name is touched; so it
    stands for the package front alone: its edges are its eager imports, and ``from P import x`` through it is an
    edge to the submodule that defines ``x`` (what runs when ``x`` is used). Counting the lazy loads as the
    ``__init__``'s own edges instead would make every submodule that imports a sibling through the front a circle
    with it, though no import ever runs round it.
    """
    files = module_files(src)
    parsed = {m: _imports(m, p) for m, p in files.items()}
    lazy = {m: _lazy_exports(files[m], m, parsed[m][1]) for m in files if files[m].name == "__init__.py"}
    graph: dict[str, set[str]] = {}
    for mod, (run, _typing_only) in parsed.items():
        edges = graph.setdefault(mod, set())
        for base, name in run:
            if base != "rosa" and not base.startswith("rosa."):
                continue
            target = base
            if name is not None and f"{base}.{name}" in files:
                target = f"{base}.{name}"
            elif name is not None and (exports := lazy.get(base)) and name in exports:
                target = exports[name]
            if target in files and target != mod:
                edges.add(target)
    return graph


def layer_of(module: str, layers: Iterable[tuple[frozenset[str], str]] = LAYERS) -> int:
    """The index in ``layers`` of ``module`` (by its first name under rosa; a __main__ module is an entry point)."""
    parts = module.split(".")
    key = "__main__" if parts[-1] == "__main__" else (parts[1] if len(parts) > 1 else "rosa")
    for i, (names, _why) in enumerate(layers):
        if key in names:
            return i
    raise KeyError(
        f"module {module}: its layer {key!r} is in no row of LAYERS; add it where its imports put it"
    )


def upward_imports(
    graph: Mapping[str, set[str]], layers: Iterable[tuple[frozenset[str], str]] = LAYERS
) -> set[tuple[str, str]]:
    """Every ``(importer, imported)`` pair whose imported module sits in a higher layer than its importer."""
    layers = tuple(layers)
    return {(a, b) for a, bs in graph.items() for b in bs if layer_of(b, layers) > layer_of(a, layers)}


def circles(graph: Mapping[str, set[str]]) -> list[frozenset[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[frozenset[str]] = []
    nodes = set(graph) | {b for bs in graph.values() for b in bs}
    for root in sorted(nodes):
        if root in index:
            continue
        work = [(root, iter(sorted(graph.get(root, ()))))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = set()
                    while True:
                        m = stack.pop()
                        on_stack.discard(m)
                        component.add(m)
                        if m == node:
                            break
                    if len(component) > 1:
                        found.append(frozenset(component))
            elif child not in index:
                index[child] = low[child] = len(index)
                stack.append(child)
                on_stack.add(child)
                work.append((child, iter(sorted(graph.get(child, ())))))
            elif child in on_stack:
                low[node] = min(low[node], index[child])
    return found


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return import_graph()


def test_the_graph_sees_the_imports_it_must(graph):
    # A top-level, a function-level and a lazily re-exported import: if the parser missed one, the checks
    # below would pass on an empty graph.
    assert "rosa.core" in graph["rosa.tokenizer"]
    assert "rosa.policy" in graph["rosa.evaluate.agents"]  # imported inside a function
    assert "rosa.train.loop" in graph["rosa.train"] or "rosa.train.config" in graph["rosa.train"]
    assert len(graph) > 100 and sum(map(len, graph.values())) > 300


def test_no_import_circles(graph):
    found = set(circles(graph))
    assert found <= set(KNOWN_CIRCLES), [sorted(c) for c in found - set(KNOWN_CIRCLES)]
    assert set(KNOWN_CIRCLES) <= found, (
        f"no longer circles, remove them from KNOWN_CIRCLES: {set(KNOWN_CIRCLES) - found}"
    )


def test_no_upward_imports(graph):
    found = upward_imports(graph)
    new = sorted(found - set(KNOWN_UPWARD))
    assert not new, "imports up the layers (importer, imported): " + ", ".join(f"{a} -> {b}" for a, b in new)
    gone = set(KNOWN_UPWARD) - found
    assert not gone, f"no longer in the graph, remove them from KNOWN_UPWARD: {sorted(gone)}"


def test_every_module_has_a_layer(graph):
    for module in graph:
        layer_of(module)  # raises, naming the module, where LAYERS misses its row


def test_the_checks_fail_on_a_graph_that_breaks_them():
    layers = ((frozenset({"core"}), "low"), (frozenset({"model"}), "mid"), (frozenset({"cli"}), "top"))
    graph = {
        "rosa.core": {"rosa.model.build"},  # up
        "rosa.model.build": {"rosa.model.families", "rosa.core"},
        "rosa.model.families": {"rosa.model.processor"},
        "rosa.model.processor": {"rosa.model.build"},  # a circle of three
        "rosa.cli.app": {"rosa.model.build", "rosa.core"},
    }
    assert upward_imports(graph, layers) == {("rosa.core", "rosa.model.build")}
    assert set(circles(graph)) == {
        frozenset({"rosa.core", "rosa.model.build", "rosa.model.families", "rosa.model.processor"})
    }
    del graph["rosa.core"]
    assert upward_imports(graph, layers) == set()
    assert circles(graph) == [frozenset({"rosa.model.build", "rosa.model.families", "rosa.model.processor"})]
    assert circles({"a": {"b"}, "b": set()}) == []
    with pytest.raises(KeyError, match="rosa.robots.base"):
        layer_of("rosa.robots.base", layers)


def test_a_lazy_package_front_resolves_names_to_their_submodules(tmp_path):
    pkg = tmp_path / "rosa" / "model"
    pkg.mkdir(parents=True)
    (tmp_path / "rosa" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text(
        "import importlib\n_EXPORTS = {'build_vla': 'rosa.model.build'}\n"
        "def __getattr__(name):\n    return getattr(importlib.import_module(_EXPORTS[name]), name)\n"
    )
    (pkg / "build.py").write_text("from rosa.model import families\n")
    (pkg / "families.py").write_text("def f():\n    from rosa.model import build_vla\n")
    graph = import_graph(tmp_path)
    assert graph["rosa.model.families"] == {"rosa.model.build"}  # through the front, inside a function
    assert graph["rosa.model"] == set()  # the front loads nothing when imported
    assert circles(graph) == [frozenset({"rosa.model.build", "rosa.model.families"})]
