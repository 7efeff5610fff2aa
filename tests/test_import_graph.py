"""The package has no import circles, function-level imports included.

Every ``import`` and ``from ... import`` statement anywhere in a module (top level, inside
functions and classes, under ``TYPE_CHECKING`` as well) is an edge from that module to the module it
names (for ``from pkg import name``: ``pkg.name`` when that is a module, else ``pkg``) and to the
packages above it, whose ``__init__`` runs first (but not to the importer's own packages). A strongly
connected set of two or more modules is a circle.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "sarl_torchrl"


def module_name(path: Path, package: Path = PACKAGE) -> str:
    parts = path.relative_to(package.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(package: Path = PACKAGE) -> dict[str, set[str]]:
    files = {module_name(p, package): p for p in package.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in files}
    for mod, path in files.items():
        is_pkg = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    origin = ".".join([*base, *([node.module] if node.module else [])])
                else:
                    origin = node.module or ""
                targets = [f"{origin}.{a.name}" if f"{origin}.{a.name}" in files else origin for a in node.names]
            else:
                continue
            for t in targets:
                # Importing a.b.c runs a/__init__ and a/b/__init__ first: edges to those packages too,
                # but not to the importer's own (already running) ancestors.
                parts = t.split(".")
                chain = [".".join(parts[:i]) for i in range(1, len(parts) + 1)]
                graph[mod] |= {c for c in chain if c in files and c != mod and not mod.startswith(c + ".")}
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components of size > 1, each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def planted(tmp_path: Path, files: dict[str, str]) -> Path:
    """A package ``sarl_torchrl`` under ``tmp_path`` with these files (relative path -> source)."""
    pkg = tmp_path / "sarl_torchrl"
    for rel, text in {"__init__.py": "", **files}.items():
        (pkg / rel).parent.mkdir(parents=True, exist_ok=True)
        (pkg / rel).write_text(text)
    return pkg


def test_the_walker_finds_a_circle_through_a_function_level_import(tmp_path):
    pkg = planted(
        tmp_path,
        {
            "a.py": "from .b import thing\n",
            "b.py": "def thing():\n    from sarl_torchrl import a\n",
            "c.py": "from . import a\n",
            "sub/__init__.py": "from . import leaf\n",  # in a package: its own submodule
            "sub/leaf.py": "from ..c import a\n",  # level 2, a name that is not a module
            "d.py": "from .sub.leaf import x\n",  # runs sub/__init__ first
        },
    )
    graph = import_graph(pkg)
    assert graph["sarl_torchrl.c"] == {"sarl_torchrl.a"}
    assert graph["sarl_torchrl.sub"] == {"sarl_torchrl.sub.leaf"}
    assert graph["sarl_torchrl.sub.leaf"] == {"sarl_torchrl.c"}  # not its own package
    assert graph["sarl_torchrl.d"] == {"sarl_torchrl.sub", "sarl_torchrl.sub.leaf"}
    assert circles(graph) == [["sarl_torchrl.a", "sarl_torchrl.b"]]


def test_the_package_has_no_import_circles():
    assert circles(import_graph()) == []


def private_imports(package: Path = PACKAGE, libraries: tuple[str, ...] = ("torchrl", "tensordict")) -> list[str]:
    """``module: name`` for each import of a private name or module (a part starting with ``_``) of ``libraries``."""
    found = []
    for path in sorted(package.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and not node.level and (node.module or "").split(".")[0] in libraries:
                names = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names if a.name.split(".")[0] in libraries]
            else:
                continue
            found += [f"{module_name(path, package)}: {n}" for n in names if any(p.startswith("_") for p in n.split("."))]
    return found


def test_no_private_torchrl_or_tensordict_imports(tmp_path):
    pkg = planted(tmp_path, {"a.py": "from torchrl.objectives.utils import _vmap_func, ValueEstimators\nimport torchrl.envs\n"})
    assert private_imports(pkg) == ["sarl_torchrl.a: torchrl.objectives.utils._vmap_func"]
    assert private_imports() == []
