"""The house's layers point down: core uses nothing of ours above it, planning uses only core, bag and report
use core at most, and no ROS client library (rclpy nodes, executors) or message package reaches core/ or
planning/. Read from the source's import statements (ast), so a new module is checked without a list."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "ros_ws" / "src" / "incision_planner" / "incision_planner"
# layer -> the layers of ours it may import
ALLOWED = {
    "core": {"core"},
    "planning": {"planning", "core"},
    "bag": {"bag"},
    "report": {"report", "core"},
}
ROS_CLIENT = ("rclpy", "incision_msgs_py", "geometry_msgs", "sensor_msgs", "std_msgs", "visualization_msgs",
              "rcl_interfaces", "builtin_interfaces")


def imports_of(path: Path, here: tuple[str, ...] | None = None) -> list[tuple[str, int]]:
    """(absolute module name, line) of every import in ``path``; relative imports resolved in the package
    (``here``: the module's dotted name as parts, by default from its place in the package)."""
    tree = ast.parse(path.read_text(), str(path))
    here = here or path.relative_to(PACKAGE.parent).with_suffix("").parts  # ("incision_planner", "core", ...)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - node.level]
                name = ".".join((*base, node.module)) if node.module else ".".join(base)
                # `from . import x`: x may be a module of the package
                found += [(f"{name}.{alias.name}", node.lineno) for alias in node.names] if not node.module else []
                found.append((name, node.lineno))
            else:
                found.append((node.module or "", node.lineno))
    return found


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_layer_imports_point_down(layer: str) -> None:
    problems = []
    for path in sorted((PACKAGE / layer).rglob("*.py")):
        for name, line in imports_of(path):
            parts = name.split(".")
            if parts[0] == "incision_planner" and len(parts) > 1:
                target = parts[1]
                if (PACKAGE / target).is_dir() and target not in ALLOWED[layer]:
                    problems.append(f"{path.relative_to(PACKAGE)}:{line} imports {name}")
                if target == "cli":
                    problems.append(f"{path.relative_to(PACKAGE)}:{line} imports {name}")
            if layer in ("core", "planning") and parts[0] in ROS_CLIENT:
                problems.append(f"{path.relative_to(PACKAGE)}:{line} imports {name} (ROS in a ROS-free layer)")
            if layer == "bag" and name in ("rclpy.node", "rclpy.executors"):
                problems.append(f"{path.relative_to(PACKAGE)}:{line} imports {name} (a node in the bag library)")
    assert not problems, "\n".join(problems)


def test_the_checker_sees_a_violation(tmp_path: Path) -> None:
    """The rule is not vacuous: an upward import written in a core module is found."""
    module = PACKAGE / "core" / "scene.py"
    names = [name for name, _ in imports_of(module)]
    assert "incision_planner.core.metrics" in names  # relative imports are resolved
    probe = tmp_path / "probe.py"
    probe.write_text("from ..ros import topics\n")
    assert "incision_planner.ros" in [n for n, _ in imports_of(probe, ("incision_planner", "core", "probe"))]


# ---- no import cycle at all inside the package ---------------------------------------------------------------

# (importer, imported) -> why that edge is left out of the cycle check. Only an optional heavy import, made
# in a function, may be listed; each entry needs its reason. Empty: the package has none that closes a cycle.
ALLOWED_CYCLE_EDGES: dict[tuple[str, str], str] = {}
# Line budgets: a module past them is split.
MAX_LINES = {"ros/planner_node.py": 250}
CORE_MAX_LINES = 600
CORE_OVER_BUDGET: set[str] = set()


def module_name(path: Path, root: Path) -> str:
    """Dotted name of a source file under ``root`` (the directory holding the top package); a package is its
    ``__init__``."""
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(package: Path) -> dict[str, dict[str, list[int]]]:
    """importer -> imported -> lines, over the modules of ``package`` (a directory with ``__init__.py``).

    Every import counts: module level, under ``if TYPE_CHECKING:``, inside functions. ``from . import x`` and
    ``from .pkg import x`` are imports of the submodule ``x`` when there is one, else of ``pkg`` (its
    ``__init__``); an import of a package is an import of its ``__init__``. Imports from outside are dropped.
    """
    root = package.parent
    modules = {module_name(p, root): p for p in sorted(package.rglob("*.py"))}
    graph: dict[str, dict[str, list[int]]] = {name: {} for name in modules}
    for name, path in modules.items():
        here = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]  # the package it is in
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = here[: len(here) - node.level + 1]
                    source = ".".join([*base, node.module] if node.module else base)
                else:
                    source = node.module or ""
                for alias in node.names:
                    submodule = f"{source}.{alias.name}"
                    targets.append(submodule if submodule in modules else source)
            for target in targets:
                while target and target not in modules and "." in target:  # `import a.b.c` of a non-module
                    target = target.rsplit(".", 1)[0]
                lines = graph[name].setdefault(target, []) if target in modules and target != name else None
                if lines is not None and node.lineno not in lines:
                    lines.append(node.lineno)
    return graph


def cycles(graph: dict[str, dict[str, list[int]]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted, in sorted order."""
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
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def cycle_report(graph: dict[str, dict[str, list[int]]], package: Path) -> list[str]:
    """One paragraph per cycle: its modules, and each import inside it as ``file:line``."""
    root = package.parent
    paragraphs = []
    for component in cycles(graph):
        lines = [f"import cycle among {', '.join(component)}:"]
        for a in component:
            source = package / Path(*a.split(".")[1:])
            file = (source / "__init__.py" if source.is_dir() else source.with_suffix(".py")).relative_to(root)
            lines += [f"  {file}:{line} imports {b}" for b in sorted(graph[a]) if b in component
                      for line in graph[a][b]]
        paragraphs.append("\n".join(lines))
    return paragraphs


def test_no_import_cycle_in_the_package() -> None:
    graph = import_graph(PACKAGE)
    stale = [edge for edge in ALLOWED_CYCLE_EDGES if edge[1] not in graph.get(edge[0], {})]
    assert not stale, f"ALLOWED_CYCLE_EDGES lists imports that are gone: {stale}"
    for a, b in ALLOWED_CYCLE_EDGES:
        del graph[a][b]
    problems = cycle_report(graph, PACKAGE)
    assert not problems, "\n".join(problems)


def test_the_cycle_finder_sees_a_cycle(tmp_path: Path) -> None:
    """Not vacuous: a 2-module cycle through a function-level `from . import` is found, with its lines; the
    same package without it has none; the real graph resolves relative and package imports."""
    package = tmp_path / "probe"
    (package / "sub").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "a.py").write_text("from .sub import thing\n")
    (package / "sub" / "__init__.py").write_text("from .leaf import thing\n")
    (package / "sub" / "leaf.py").write_text("import os\n\n\ndef late():\n    from .. import a\n    return a\n")
    graph = import_graph(package)
    assert graph["probe.a"] == {"probe.sub": [1]}  # `from .pkg import name`: the package's __init__
    assert graph["probe.sub"] == {"probe.sub.leaf": [1]}
    assert graph["probe.sub.leaf"] == {"probe.a": [5]}  # in a function, `from .. import a`: the module a
    assert cycles(graph) == [["probe.a", "probe.sub", "probe.sub.leaf"]]
    report = cycle_report(graph, package)
    assert "probe/sub/leaf.py:5 imports probe.a" in report[0] and "probe/a.py:1 imports probe.sub" in report[0]
    (package / "sub" / "leaf.py").write_text("import os\n")
    assert cycles(import_graph(package)) == []
    real = import_graph(PACKAGE)
    assert "incision_planner.core.metrics" in real["incision_planner.core.scene"]


def _lines(path: Path) -> int:
    return len(path.read_text().splitlines())


def test_module_sizes() -> None:
    over = [f"{name}: {_lines(PACKAGE / name)} lines > {limit}" for name, limit in MAX_LINES.items()
            if _lines(PACKAGE / name) > limit]
    for path in sorted((PACKAGE / "core").rglob("*.py")):
        name = path.relative_to(PACKAGE).as_posix()
        if name not in CORE_OVER_BUDGET and _lines(path) > CORE_MAX_LINES:
            over.append(f"{name}: {_lines(path)} lines > {CORE_MAX_LINES}")
    assert not over, "modules over their line budget:\n" + "\n".join(over)
