"""The package's layers import only downward: retime < data < sim < expert < policy < control < eval < serve.

A pure parse of ``src/tempovla/**/*.py`` (nothing is imported or run): every ``import`` and ``from ... import`` counts,
the lazy ones inside functions too, relative ones resolved, and ``importlib.import_module("tempovla....")`` with a
literal name. The top-level modules ``common.py``, ``quiet.py`` and the package's ``__init__.py`` lie below every
folder; ``cli.py``, the ``tempovla`` command that composes the stages, lies above them all. A folder may import its own
modules and any layer below it, never one above. No two modules import each other, directly or through others, lazily
or not (an import under ``if __name__ == "__main__":`` runs in a script, where the module is ``__main__``, and does not
count).
"""

from __future__ import annotations

import ast
import itertools
import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "tempovla"

#: The folders of ``src/tempovla``, lowest first.
ORDER = ("retime", "data", "sim", "expert", "policy", "control", "eval", "serve")
#: Top-level modules below every folder (``__init__``: the package itself, its ``__version__``).
BOTTOM = ("__init__", "common", "quiet")
#: Top-level modules above every folder.
TOP = ("cli",)

#: Upward imports known today, each ``(file relative to src/tempovla, imported module)``, with the note of who removes
#: it. Empty: the one found when this test was written (``data/cli.py`` reading the simulator's task table for
#: ``export --format libero``) is now injected by ``tempovla.cli``. An entry here that no longer occurs fails the test,
#: so the list only shrinks.
KNOWN_UPWARD: frozenset[tuple[str, str]] = frozenset()


def rank(layer: str) -> int:
    """The layer's height: -1 for the bottom modules, ``len(ORDER)`` for the top ones."""
    if layer in BOTTOM:
        return -1
    if layer in TOP:
        return len(ORDER)
    if layer in ORDER:
        return ORDER.index(layer)
    raise ValueError(f"{layer!r} is in no layer: add it to ORDER, BOTTOM or TOP in tests/test_layers.py")


def layer_of(relative: Path) -> str:
    """``data/cli.py`` -> ``data``; ``common.py`` -> ``common``."""
    return relative.parts[0] if len(relative.parts) > 1 else relative.stem


@dataclass(frozen=True)
class Upward:
    """One import of a higher layer."""

    file: str  # relative to src/tempovla, with "/"
    line: int
    module: str
    source: str  # the importing file's layer
    target: str  # the imported module's layer

    def __str__(self) -> str:
        return (
            f"{self.file}:{self.line}: {self.source} imports {self.module} ({self.target} is above {self.source} in "
            f"{' < '.join(ORDER)})"
        )


def imported_modules(tree: ast.AST, package: tuple[str, ...]) -> list[tuple[int, str]]:
    """``(line, dotted name)`` of every module the tree imports, anywhere in it; ``package`` is the dotted package of
    the file (``("tempovla", "data")`` for ``tempovla/data/cli.py``), for relative imports."""
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package[: len(package) - node.level + 1]
                base = ".".join([*parent, *([node.module] if node.module else [])])
            # ``from tempovla import data`` imports the subpackage; ``from tempovla.data import x`` the package data
            if base == "tempovla":
                out += [(node.lineno, f"tempovla.{alias.name}") for alias in node.names]
            else:
                out.append((node.lineno, base))
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute | ast.Name)
            and (node.func.attr if isinstance(node.func, ast.Attribute) else node.func.id) == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            out.append((node.lineno, node.args[0].value))
    return out


def target_layer(module: str) -> str | None:
    """The layer of a dotted module name, None outside tempovla; ``tempovla`` itself and its attributes
    (``tempovla.__version__``) are the package's ``__init__``."""
    parts = module.split(".")
    if parts[0] != "tempovla":
        return None
    if len(parts) == 1 or parts[1] not in (*ORDER, *BOTTOM, *TOP):
        return "__init__"
    return parts[1]


def check_source(source: str, relative: Path) -> list[Upward]:
    """The upward imports of one file's source; ``relative`` is its path under ``src/tempovla``."""
    tree = ast.parse(source, filename=str(relative))
    package = ("tempovla", *relative.parts[:-1])  # a package's __init__.py and its modules alike
    source_layer = layer_of(relative)
    out = []
    for line, module in imported_modules(tree, package):
        target = target_layer(module)
        if target is not None and rank(target) > rank(source_layer):
            out.append(Upward(relative.as_posix(), line, module, source_layer, target))
    return out


def upward_imports(package_root: Path) -> list[Upward]:
    """Every upward import under ``package_root`` (a ``tempovla`` package folder), in file and line order."""
    out: list[Upward] = []
    for path in sorted(package_root.rglob("*.py")):
        out += check_source(path.read_text(encoding="utf-8"), path.relative_to(package_root))
    return out


def unexpected(package_root: Path) -> list[str]:
    """What the layer check reports for a package folder: its upward imports not in :data:`KNOWN_UPWARD`."""
    return [str(u) for u in upward_imports(package_root) if (u.file, u.module) not in KNOWN_UPWARD]


def test_the_package_imports_only_downward() -> None:
    found = unexpected(PACKAGE)
    assert not found, "upward imports:\n" + "\n".join(found)
    gone = KNOWN_UPWARD - {(u.file, u.module) for u in upward_imports(PACKAGE)}
    assert not gone, f"KNOWN_UPWARD lists imports that no longer occur, remove them: {sorted(gone)}"


def test_every_folder_and_top_level_module_has_a_layer() -> None:
    for path in PACKAGE.rglob("*.py"):
        rank(layer_of(path.relative_to(PACKAGE)))  # raises naming the unplaced folder


def test_a_planted_upward_import_fails_naming_file_line_and_layers(tmp_path: Path) -> None:
    copy = tmp_path / "tempovla"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__", "assets"))
    before = upward_imports(copy)
    target = copy / "data" / "episodes.py"
    lines = target.read_text(encoding="utf-8").splitlines()
    # a lazy import inside a function, the kind that hides best
    lines += [
        "",
        "",
        "def _planted():",
        "    from tempovla.policy.train import load_policy",
        "",
        "    return load_policy",
    ]
    target.write_text("\n".join(lines) + "\n", encoding="utf-8")
    planted = [u for u in upward_imports(copy) if u not in before]
    assert len(planted) == 1
    u = planted[0]
    line = len(lines) - 2  # the import's line, 1-based
    assert (u.file, u.line, u.source, u.target) == ("data/episodes.py", line, "data", "policy")
    # what the check reports: the file and line, what it imports, and the two layers
    assert f"data/episodes.py:{line}: data imports tempovla.policy.train (policy is above data in retime < " in (
        "\n".join(unexpected(copy))
    )


@pytest.mark.parametrize(
    ("relative", "source", "expected"),
    [
        # relative imports resolve against the file's package
        ("retime/core.py", "def f():\n    from ..sim import env\n", [(2, "tempovla.sim", "retime", "sim")]),
        ("retime/core.py", "from . import layout\nfrom .segment import x\n", []),
        ("sim/env.py", "import tempovla.eval.metrics as m\n", [(1, "tempovla.eval.metrics", "sim", "eval")]),
        ("sim/env.py", "from tempovla import eval\n", [(1, "tempovla.eval", "sim", "eval")]),
        (
            "sim/env.py",
            "import importlib\nimportlib.import_module('tempovla.policy.model')\n",
            [(2, "tempovla.policy.model", "sim", "policy")],
        ),
        # the bottom modules reach nothing above them; the package's __version__ is bottom; cli.py may import all
        ("common.py", "from tempovla.retime import retime\n", [(1, "tempovla.retime", "common", "retime")]),
        ("serve/server.py", "from tempovla import __version__\nfrom tempovla.common import x\n", []),
        ("cli.py", "from tempovla.serve import server\nfrom tempovla.sim.env import task_info\n", []),
        # downward and sideways within a folder are fine; other packages are not ours to check
        ("eval/cli.py", "from tempovla.sim.env import task_info\nfrom tempovla.eval import jobs\nimport numpy\n", []),
    ],
)
def test_the_checker_on_synthetic_sources(relative: str, source: str, expected: list[tuple]) -> None:
    found = check_source(source, Path(relative))
    assert [(u.line, u.module, u.source, u.target) for u in found] == expected


def _outside_main_guard(tree: ast.Module) -> ast.Module:
    """The module without its ``if __name__ == "__main__":`` blocks."""

    def is_main_guard(node: ast.stmt) -> bool:
        test = node.test if isinstance(node, ast.If) else None
        return (
            isinstance(test, ast.Compare)
            and isinstance(test.left, ast.Name)
            and test.left.id == "__name__"
            and any(isinstance(c, ast.Constant) and c.value == "__main__" for c in test.comparators)
        )

    return ast.Module(body=[n for n in tree.body if not is_main_guard(n)], type_ignores=[])


def module_name(relative: Path) -> str:
    """``data/episodes.py`` -> ``tempovla.data.episodes``; ``data/__init__.py`` -> ``tempovla.data``."""
    parts = ["tempovla", *relative.parts[:-1]]
    return ".".join(parts if relative.stem == "__init__" else [*parts, relative.stem])


def import_graph(package_root: Path) -> dict[str, dict[str, int]]:
    """``{module: {imported tempovla module: line}}`` over the package's files; an import of a name that is no module
    of the package (``from tempovla.data.episodes import Episode``) is an import of the module that holds it."""
    files = {module_name(p.relative_to(package_root)): p for p in sorted(package_root.rglob("*.py"))}
    graph: dict[str, dict[str, int]] = {}
    for name, path in files.items():
        relative = path.relative_to(package_root)
        package = tuple(name.split(".")) if relative.stem == "__init__" else tuple(name.split(".")[:-1])
        tree = _outside_main_guard(ast.parse(path.read_text(encoding="utf-8"), filename=str(relative)))
        edges: dict[str, int] = {}
        for line, module in imported_modules(tree, package):
            while module and module not in files:
                module = module.rpartition(".")[0]
            if module and module != name and module != "tempovla":
                edges.setdefault(module, line)
        graph[name] = edges
    return graph


def import_cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """One circle per strongly connected group of modules (Tarjan's algorithm), each as the path that closes it."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    groups: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for nxt in graph.get(node, {}):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            group = []
            while True:
                member = stack.pop()
                group.append(member)
                if member == node:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return [shortest_circle(graph, group) for group in groups]


def shortest_circle(graph: dict[str, dict[str, int]], group: list[str]) -> list[str]:
    """The shortest path inside a strongly connected ``group`` from its first member back to it (breadth first: a
    greedy walk can run into a member whose way back is already used)."""
    members, start = set(group), group[0]
    came_from: dict[str, str] = {}
    frontier = [start]
    while frontier:
        following = []
        for node in frontier:
            for nxt in graph[node]:
                if nxt == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(came_from[path[-1]])
                    return [*reversed(path), start]
                if nxt in members and nxt not in came_from:
                    came_from[nxt] = node
                    following.append(nxt)
        frontier = following
    raise AssertionError(f"{group} is not strongly connected")


def describe_cycle(cycle: list[str], graph: dict[str, dict[str, int]]) -> str:
    return " -> ".join(f"{a} (line {graph[a][b]})" for a, b in itertools.pairwise(cycle)) + f" -> {cycle[-1]}"


def test_no_module_imports_itself_through_others() -> None:
    graph = import_graph(PACKAGE)
    found = [describe_cycle(c, graph) for c in import_cycles(graph)]
    assert not found, "import circles:\n" + "\n".join(found)


def test_a_planted_lazy_circle_is_found_naming_its_path(tmp_path: Path) -> None:
    copy = tmp_path / "tempovla"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__", "assets"))
    target = copy / "retime" / "layout.py"
    source = target.read_text(encoding="utf-8")
    # retime/segment.py imports retime/layout.py; a lazy import back closes a circle
    assert "tempovla.retime.layout" in nx_reach(import_graph(copy), "tempovla.retime.segment")
    target.write_text(
        source + "\n\ndef _planted():\n    from tempovla.retime.segment import segment\n\n    return segment\n"
    )
    cycles = import_cycles(import_graph(copy))
    assert len(cycles) == 1 and {"tempovla.retime.layout", "tempovla.retime.segment"} <= set(cycles[0])
    assert cycles[0][0] == cycles[0][-1]  # a closed path
    # under a script's main guard the same import makes no circle
    target.write_text(source + '\n\nif __name__ == "__main__":\n    from tempovla.retime.segment import segment\n')
    assert import_cycles(import_graph(copy)) == []


def nx_reach(graph: dict[str, dict[str, int]], start: str) -> set[str]:
    """The modules ``start`` imports, directly or through others."""
    seen, todo = set(), [start]
    while todo:
        for nxt in graph.get(todo.pop(), {}):
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


def test_the_circle_finder_on_a_small_graph() -> None:
    graph = {"a": {"b": 1}, "b": {"c": 2}, "c": {"a": 3, "d": 4}, "d": {}, "e": {"e": 5}}
    assert import_cycles(graph) == [["a", "b", "c", "a"]]  # a self-import is no circle between modules
    # a greedy walk a -> b -> c would be stuck at c, whose only way on is back to b
    tangled = {"a": {"b": 1}, "b": {"c": 2, "a": 3}, "c": {"b": 4}}
    assert import_cycles(tangled) == [["a", "b", "a"]]
    assert describe_cycle(["a", "b", "c", "a"], graph) == "a (line 1) -> b (line 2) -> c (line 3) -> a"
