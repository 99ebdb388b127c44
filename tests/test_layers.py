"""The packages build on each other in one direction: envs <- policies <- hybrid <- train.

Every `import` / `from ... import` (top level or inside a function, relative ones resolved) and every
`importlib.import_module("...")` call with a literal name is read with `ast`, so an import hidden in a
function to dodge a cycle counts too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("envs", "policies", "hybrid", "train")  # each may import only the ones before it
FORBIDDEN = {layer: frozenset(LAYERS[i + 1 :]) for i, layer in enumerate(LAYERS)}


def imported_modules(source: str, package: str) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in `source`, a module of `package` (for relative imports)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1])
                found.append((node.lineno, f"{base}.{node.module}" if node.module else base))
            else:
                found.append((node.lineno, node.module or ""))
        elif (
            isinstance(node, ast.Call)
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if name == "import_module":
                found.append((node.lineno, node.args[0].value))
    return found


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


def test_no_package_imports_a_layer_above_it():
    problems, checked = [], 0
    for layer in LAYERS:
        for path in sorted((ROOT / layer).rglob("*.py")):
            checked += 1
            problems += violations(path.read_text(), str(path.relative_to(ROOT)), _package_of(path))
    assert checked > 40
    assert problems == [], "imports against the layering envs <- policies <- hybrid <- train:\n" + "\n".join(problems)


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
