"""The packages build on each other in one direction: envs <- policies <- hybrid <- train, and no module
imports itself back through others (no import cycles).

Every `import` / `from ... import` (top level, inside a function, or under `if TYPE_CHECKING:`, relative ones
resolved) and every `importlib.import_module("...")` call with a literal name is read with `ast`, so an import
hidden in a function to dodge a cycle counts too: a lazy import hides a circle, it does not remove it.

The module graph (`import_graph`) has one node per module of envs/, policies/, hybrid/ and train/ (a package is
its `__init__.py`) and one edge per import of another module of the tree (third-party ones are left out):

- `import a.b.c` (and `import_module("a.b.c")`) is an edge to the longest of a.b.c, a.b, a that is a module;
- `from pkg import name` is an edge to `pkg.name` when that is a submodule; otherwise, when `pkg` is a package
  whose `__init__.py` re-exports `name` from a module (`from pkg.mod import name`), an edge to where it comes
  from (resolved again if that is a package); otherwise an edge to `pkg` itself;
- a module's import of itself is left out.

So a package's `__init__.py` importing its own submodules (the usual re-export) is an edge like any other,
and a submodule that takes a sibling's name through the package (`from hybrid import ConfigError`) depends on
the sibling, not on the `__init__`, which would close a false cycle. A plain `import envs` inside envs/ (to
reach `envs.X` later) does depend on the whole `__init__` and is counted as such.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("envs", "policies", "hybrid", "train")  # each may import only the ones before it
FORBIDDEN = {layer: frozenset(LAYERS[i + 1 :]) for i, layer in enumerate(LAYERS)}


def _imports(source: str, package: str) -> Iterator[tuple[int, str, tuple[str, ...]]]:
    """(line, absolute module name, names taken from it) of every import in `source`, a module of `package`
    (for relative imports); the names are those of a `from ... import`, empty for the other forms."""
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name, ()
        elif isinstance(node, ast.ImportFrom):
            names = tuple(alias.name for alias in node.names)
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1])
                yield node.lineno, (f"{base}.{node.module}" if node.module else base), names
            else:
                yield node.lineno, node.module or "", names
        elif (
            isinstance(node, ast.Call)
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if name == "import_module":
                yield node.lineno, node.args[0].value, ()


def imported_modules(source: str, package: str) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in `source`, a module of `package` (for relative imports)."""
    return [(line, module) for line, module, _ in _imports(source, package)]


def violations(source: str, filename: str, package: str) -> list[str]:
    """'file:line imports module' for each import of `source` that reaches into a layer above `package`'s."""
    forbidden = FORBIDDEN[package.split(".")[0]]
    return [
        f"{filename}:{line} imports {module}"
        for line, module in imported_modules(source, package)
        if module.split(".")[0] in forbidden
    ]


def _package_of(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).parts[:-1])  # a package's __init__.py and its modules alike


def _module_of(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


# A module: its name -> (source, the package its relative imports resolve against, whether it is a package).
Sources = Mapping[str, tuple[str, str, bool]]


def tree_sources() -> dict[str, tuple[str, str, bool]]:
    """Every module of the four layers, read from disk."""
    found = {}
    for layer in LAYERS:
        for path in sorted((ROOT / layer).rglob("*.py")):
            found[_module_of(path)] = (path.read_text(), _package_of(path), path.name == "__init__.py")
    return found


def _re_exports(sources: Sources) -> dict[str, dict[str, str]]:
    """package -> {name: the module its `__init__` takes it from}, for every `from X import name` there."""
    table: dict[str, dict[str, str]] = {}
    for module, (source, package, is_package) in sources.items():
        if is_package:
            for _, origin, names in _imports(source, package):
                for name in names:
                    table.setdefault(module, {})[name] = origin
    return table


def _resolve(module: str, names: tuple[str, ...], sources: Sources, exports: Mapping) -> set[str]:
    """The modules of the tree an import of `names` from `module` (or of `module` itself) depends on."""
    if not names:
        parts = module.split(".")
        for end in range(len(parts), 0, -1):
            if ".".join(parts[:end]) in sources:
                return {".".join(parts[:end])}
        return set()
    targets = set()
    for name in names:
        seen = {module}
        target = module
        while f"{target}.{name}" not in sources and name in exports.get(target, {}):
            target = exports[target][name]  # a re-export: follow it to where the name comes from
            if target in seen:
                break
            seen.add(target)
        target = f"{target}.{name}" if f"{target}.{name}" in sources else target
        targets |= _resolve(target, (), sources, exports)
    return targets


def import_graph(sources: Sources) -> dict[str, dict[str, int]]:
    """module -> {module it imports: the first line that does} over the modules of `sources` (docstring's rules)."""
    exports = _re_exports(sources)
    graph: dict[str, dict[str, int]] = {}
    for module, (source, package, _) in sources.items():
        edges = graph.setdefault(module, {})
        for line, target, names in _imports(source, package):
            for dependency in _resolve(target, names, sources, exports) - {module}:
                edges.setdefault(dependency, line)
    return graph


def strongly_connected(graph: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm, without recursion),
    each sorted, in sorted order."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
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
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1:
                        found.append(sorted(component))
            elif child not in index:
                index[child] = low[child] = len(index)
                stack.append(child)
                on_stack.add(child)
                work.append((child, iter(sorted(graph.get(child, ())))))
            elif child in on_stack:
                low[node] = min(low[node], index[child])
    return sorted(found)


def a_cycle(graph: Mapping[str, Mapping[str, int]], component: list[str]) -> list[str]:
    """One cycle through the first module of `component` (a strongly connected component), as 'module:line ->'
    steps: the shortest path back to it inside the component (breadth first)."""
    start, members = component[0], set(component)
    came_from: dict[str, str] = {}
    frontier = [start]
    while frontier and start not in came_from:
        following = []
        for node in frontier:
            for child in sorted(graph[node]):
                if child in members and child not in came_from:
                    came_from[child] = node
                    following.append(child)
        frontier = following
    path = [start]
    while len(path) == 1 or path[-1] != start:
        path.append(came_from[path[-1]])
    path.reverse()  # start -> ... -> start
    return [f"{a}:{graph[a][b]} imports {b}" for a, b in zip(path, path[1:], strict=False)]


def cycles_report(sources: Sources) -> list[str]:
    """One line per import cycle among `sources`: its modules and one concrete loop through them."""
    graph = import_graph(sources)
    return [
        f"{', '.join(component)}: " + "; ".join(a_cycle(graph, component)) for component in strongly_connected(graph)
    ]


def test_no_package_imports_a_layer_above_it():
    problems, checked = [], 0
    for layer in LAYERS:
        for path in sorted((ROOT / layer).rglob("*.py")):
            checked += 1
            problems += violations(path.read_text(), str(path.relative_to(ROOT)), _package_of(path))
    assert checked > 40
    assert problems == [], "imports against the layering envs <- policies <- hybrid <- train:\n" + "\n".join(problems)


def test_no_import_cycles():
    sources = tree_sources()
    graph = import_graph(sources)
    assert len(graph) > 40 and sum(map(len, graph.values())) > 100  # the reading found the tree's imports
    cycles = cycles_report(sources)
    assert cycles == [], "import cycles (move the shared code below both ends):\n" + "\n".join(cycles)


@pytest.mark.parametrize(
    "package, source, expected",
    [
        ("envs", "import policies\n", ["envs/x.py:1 imports policies"]),
        ("envs", "x = 1\nfrom hybrid.mcts import search\n", ["envs/x.py:2 imports hybrid.mcts"]),
        ("envs.generators", "def f():\n    from train.ppo import main\n", ["envs/x.py:2 imports train.ppo"]),
        (
            "policies",
            "import importlib\nm = importlib.import_module('hybrid.mcts')\n",
            ["envs/x.py:2 imports hybrid.mcts"],
        ),
        ("policies", "from importlib import import_module\nimport_module('train')\n", ["envs/x.py:2 imports train"]),
        ("hybrid.mcts", "import envs, policies.pibt\nfrom hybrid import errors\n", []),
        ("hybrid.mcts", "import numpy as np, train.common as c\n", ["envs/x.py:1 imports train.common"]),
        ("train", "import envs, policies, hybrid, train\n", []),
    ],
)
def test_the_checker_finds_violations(package, source, expected):
    assert violations(source, "envs/x.py", package) == expected


def test_relative_imports_resolve_against_the_package():
    assert imported_modules("from .grid import Grid\nfrom .. import rules\n", "envs.generators") == [
        (1, "envs.generators.grid"),
        (2, "envs"),
    ]
    assert violations("from ..hybrid import x\n", "policies/sub/m.py", "policies.sub") == []  # policies.hybrid
    assert _package_of(ROOT / "envs" / "generators" / "cooperative.py") == "envs.generators"
    assert _package_of(ROOT / "envs" / "generators" / "__init__.py") == "envs.generators"
    assert _package_of(ROOT / "envs" / "grid.py") == "envs"
    assert _module_of(ROOT / "envs" / "generators" / "__init__.py") == "envs.generators"
    assert _module_of(ROOT / "envs" / "grid.py") == "envs.grid"


def _modules(**files: str) -> dict[str, tuple[str, str, bool]]:
    """A synthetic tree: `a__init__="..."` is package a's `__init__.py`, `a__b="..."` module a.b."""
    found = {}
    for key, source in files.items():
        parts = key.split("__")
        is_package = parts[-1] == "init"
        module = ".".join(parts[:-1] if is_package else parts)
        found[module] = (source, module if is_package else ".".join(parts[:-1]), is_package)
    return found


def test_the_detector_finds_a_cycle_even_through_a_function_level_import():
    sources = _modules(
        p__init="",
        p__a="from p.b import g\n",
        p__b="def g():\n    from p import c\n",  # lazy, still an edge
        p__c="import p.a\n",
    )
    assert cycles_report(sources) == [
        "p.a, p.b, p.c: p.a:1 imports p.b; p.b:2 imports p.c; p.c:1 imports p.a",
    ]


@pytest.mark.parametrize(
    "files, expected",
    [
        ({"p__init": "", "p__a": "import p.b\n", "p__b": "import p.a\n"}, [["p.a", "p.b"]]),
        ({"p__init": "", "p__a": "from . import b\n", "p__b": "from .a import x\n"}, [["p.a", "p.b"]]),
        (
            {"p__init": "", "p__a": "import importlib\nimportlib.import_module('p.b')\n", "p__b": "from p import a\n"},
            [["p.a", "p.b"]],
        ),
        (
            {"p__init": "", "p__a": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from p.b import B\n",
             "p__b": "from p.a import A\n"},
            [["p.a", "p.b"]],
        ),
        # the usual re-export: p's __init__ imports its submodules, a takes b's name through p
        ({"p__init": "from p.a import A\nfrom p.b import B\n", "p__a": "from p import B\n", "p__b": "x = 1\n"}, []),
        # re-exported through a subpackage's __init__ too
        (
            {"p__init": "from p.q import B\n", "p__q__init": "from p.q.b import B\n", "p__q__b": "import p.a\n",
             "p__a": "from p import B\n"},
            [["p.a", "p.q.b"]],
        ),
        # a name the __init__ defines itself: the dependency is on the __init__, which imports a back
        ({"p__init": "from p.a import A\nX = 1\n", "p__a": "from p import X\n"}, [["p", "p.a"]]),
        # a plain import of the package from inside it depends on the whole __init__
        ({"p__init": "from p.a import A\n", "p__a": "def f():\n    import p\n"}, [["p", "p.a"]]),
        # third-party imports and a module importing itself are not edges
        ({"p__init": "import numpy\nfrom p import p\n", "p__a": "import numpy.linalg\nimport p.a\n"}, []),
        ({"p__init": "", "p__a": "import p.b\n", "p__b": "import p.c\n", "p__c": "x = 1\n"}, []),
    ],
)  # fmt: skip
def test_the_detector_on_synthetic_trees(files, expected):
    assert strongly_connected(import_graph(_modules(**files))) == expected
