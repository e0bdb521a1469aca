"""The module graph of ``armsearch`` has no circles.

Every ``import`` and ``from ... import`` statement of every module under ``src/armsearch`` counts, those
inside functions and ``if TYPE_CHECKING:`` blocks included (a type-only circle is still a circle of the
design). ``from package import name`` is an edge to ``package.name`` when that is a module, else to
``package``; a module is not taken to import its parent packages.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = "armsearch"
SOURCE = Path(__file__).resolve().parents[1] / "src" / PACKAGE
#: The layers under the front door (armsearch.api): none of them may import it or the command line.
BELOW_API = ("pomdp", "solvers", "search", "planners", "evaluation", "robot")


def module_files(root: Path = SOURCE) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` under ``root`` (a package is its ``__init__``)."""
    modules = {}
    for path in sorted(root.rglob("*.py")):
        parts = (PACKAGE, *path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules[".".join(parts)] = path
    return modules


def _known(name: str, modules: dict[str, Path]) -> str | None:
    """The longest prefix of ``name`` that is one of ``modules`` (None: outside the package)."""
    parts = name.split(".")
    for end in range(len(parts), 0, -1):
        candidate = ".".join(parts[:end])
        if candidate in modules:
            return candidate
    return None


def imports_of(module: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The package's modules that ``module`` imports, anywhere in its file."""
    is_package = path.name == "__init__.py"
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            found.update(t for alias in node.names if (t := _known(alias.name, modules)) is not None)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = module.split(".")[: len(module.split(".")) - node.level + is_package]
                base = ".".join([*anchor, *([node.module] if node.module else [])])
            else:
                base = node.module or ""
            for alias in node.names:
                target = f"{base}.{alias.name}"
                found.add(target) if target in modules else found.update(
                    t for t in [_known(base, modules)] if t is not None)
    found.discard(module)
    return found


def import_graph(root: Path = SOURCE) -> dict[str, set[str]]:
    modules = module_files(root)
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One circle per strongly connected component of more than one module (Tarjan), as ``[a, b, ..., a]``
    (a shortest one through the component's first module)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[set[str]] = []

    def connect(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt not in index:
                connect(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = set()
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.add(member)
                if member == node:
                    break
            if len(component) > 1:
                components.append(component)

    for node in sorted(graph):
        if node not in index:
            connect(node)
    return [_circle_in(graph, component) for component in components]


def _circle_in(graph: dict[str, set[str]], component: set[str]) -> list[str]:
    """A shortest circle through the component's first module (breadth-first back to it)."""
    start = min(component)
    parents: dict[str, str] = {}
    frontier = [start]
    while frontier:
        following = []
        for node in frontier:
            for nxt in sorted(graph[node] & component):
                if nxt == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(parents[path[-1]])
                    return [*reversed(path), start]
                if nxt not in parents:
                    parents[nxt] = node
                    following.append(nxt)
        frontier = following
    raise AssertionError(f"no circle through {start} in its component")  # pragma: no cover


def test_the_module_graph_has_no_circles() -> None:
    graph = import_graph()
    assert len(graph) > 50 and "armsearch.cli.main" in graph["armsearch.__main__"]
    cycles = find_cycles(graph)
    assert not cycles, "import circles:\n" + "\n".join(" -> ".join(cycle) for cycle in cycles)


def test_the_layers_under_the_front_door_do_not_import_it_or_the_command_line() -> None:
    for module, targets in import_graph().items():
        if module.split(".")[1:2] and module.split(".")[1] in BELOW_API:
            above = sorted(t for t in targets if t == "armsearch.api" or t.startswith("armsearch.cli"))
            assert not above, f"{module} imports {', '.join(above)}, which sit above it"


def test_the_command_line_modules_do_not_import_each_other_in_a_circle() -> None:
    graph = import_graph()
    robot, search = "armsearch.cli.robot_commands", "armsearch.cli.search_commands"
    assert search not in graph[robot] and robot not in graph[search]


def test_the_checker_finds_a_circle_and_names_it(tmp_path: Path) -> None:
    package = tmp_path / PACKAGE
    (package / "sub").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "sub" / "__init__.py").write_text("from . import b\n")
    (package / "a.py").write_text("def f():\n    from armsearch.sub import b\n")
    (package / "sub" / "b.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                                          "    import armsearch.c\n")
    (package / "c.py").write_text("from .a import f\nimport numpy\n")
    graph = import_graph(package)
    assert graph["armsearch.sub"] == {"armsearch.sub.b"}
    assert find_cycles(graph) == [["armsearch.a", "armsearch.sub.b", "armsearch.c", "armsearch.a"]]
