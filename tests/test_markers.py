"""A test that starts processes carries the `graph` marker, so `make test-fast` and colcon (`-m "not graph and
not slow and not setup_from_scratch"`) never start a node, a graph or a subprocess of the product.

Read from the test modules' source (ast), so a new test is checked without a list: a test "starts processes"
when its body, a helper or fixture it uses (by name, also across test modules it imports from), or a class it
uses, touches subprocess / multiprocessing / os.system-like calls, graph_helpers, rclpy.init / create_node /
rclpy.node.Node, or the local graph (LocalGraph, executable). The marker may sit on the test, or on its module
(`pytestmark`). Module-level code that touches them needs the module's marker.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable
from pathlib import Path

TESTS = Path(__file__).resolve().parent

# Any use of these modules (or of a name imported from them) starts processes or a ROS context.
PROCESS_MODULES = {"subprocess", "multiprocessing", "pty", "graph_helpers"}
# module -> its attributes that start processes or a ROS context / node
PROCESS_ATTRIBUTES = {
    "os": {"system", "popen", "fork", "forkpty", "posix_spawn", "posix_spawnp", "spawnl", "spawnle", "spawnlp",
           "spawnv", "spawnve", "spawnvp", "execv", "execve", "execvp", "execl"},
    "rclpy": {"init", "create_node", "spin", "spin_once"},
    "rclpy.node": {"Node"},
    "rclpy.executors": {"SingleThreadedExecutor", "MultiThreadedExecutor"},
    "concurrent.futures": {"ProcessPoolExecutor"},
    "incision_planner.apps.local_graph": {"LocalGraph", "executable"},
    "launch": {"LaunchService"},
}


def _is_process_target(module: str, attribute: str | None = None) -> bool:
    if module.split(".")[0] in PROCESS_MODULES:
        return True
    return attribute is not None and attribute in PROCESS_ATTRIBUTES.get(module, set())


class _Module:
    """One test module: what its names stand for, and which top-level names start processes."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.tree = ast.parse(path.read_text(), str(path))
        self.modules: dict[str, str] = {}  # local name -> module (import x / import x as y)
        self.imported: dict[str, tuple[str, str]] = {}  # local name -> (module, name) (from x import name)
        for node in ast.walk(self.tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.asname:
                        self.modules[alias.asname] = alias.name
                    else:
                        self.modules[alias.name.split(".")[0]] = alias.name.split(".")[0]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                for alias in node.names:
                    self.imported[alias.asname or alias.name] = (node.module, alias.name)
            elif (isinstance(node, ast.Assign) and isinstance(node.value, ast.Call)  # x = pytest.importorskip("x")
                  and isinstance(node.value.func, ast.Attribute) and node.value.func.attr == "importorskip"
                  and node.value.args and isinstance(node.value.args[0], ast.Constant)):
                for target in node.targets:
                    if isinstance(target, ast.Name):
                        self.modules[target.id] = str(node.value.args[0].value)
        self.definitions = {node.name: node for node in self.tree.body
                            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef)}

    def direct_uses(self, nodes: Iterable[ast.AST]) -> list[tuple[int, str]]:
        """(line, what) of every process-starting use in ``nodes`` (annotations skipped: they start nothing)."""
        found = []
        for node in _walk_without_annotations(nodes):
            if isinstance(node, ast.Import | ast.ImportFrom) and not getattr(node, "level", 0):
                names = [node.module or ""] if isinstance(node, ast.ImportFrom) else [a.name for a in node.names]
                found += [(node.lineno, f"import {n}") for n in names if n.split(".")[0] in PROCESS_MODULES]
            elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
                module = self.modules.get(node.value.id)
                if module is None and node.value.id in self.imported:
                    module = ".".join(self.imported[node.value.id])  # from rclpy import node; node.Node
                if module is not None and _is_process_target(module, node.attr):
                    found.append((node.lineno, f"{node.value.id}.{node.attr}"))
            elif isinstance(node, ast.Name) and node.id in self.imported:
                module, name = self.imported[node.id]
                if _is_process_target(module, name):
                    found.append((node.lineno, f"{node.id} (from {module})"))
        return found

    def referenced_names(self, node: ast.AST) -> set[str]:
        """Names a definition refers to: in its body, and a function's parameters (pytest fixtures)."""
        names = {n.id for n in _walk_without_annotations(_body_of(node)) if isinstance(n, ast.Name)}
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            names |= {a.arg for a in (*node.args.posonlyargs, *node.args.args, *node.args.kwonlyargs)}
        return names


def _body_of(node: ast.AST) -> list[ast.AST]:
    """A definition without its decorators (they run at import: module-level code)."""
    if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
        return [node.args, *node.body]
    if isinstance(node, ast.ClassDef):
        return [*node.bases, *node.keywords, *node.body]
    return [node]


def _walk_without_annotations(nodes: Iterable[ast.AST]) -> Iterable[ast.AST]:
    stack = list(nodes)
    while stack:
        node = stack.pop()
        yield node
        for field, value in ast.iter_fields(node):
            if field in ("annotation", "returns"):
                continue
            children = value if isinstance(value, list) else [value]
            stack += [c for c in children if isinstance(c, ast.AST)]


def _marks(decorators: Iterable[ast.AST]) -> set[str]:
    """Marker names of `pytest.mark.NAME` / `pytest.mark.NAME(...)` found in the given expressions."""
    found = set()
    for expression in decorators:
        for node in ast.walk(expression):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Attribute)
                    and node.value.attr == "mark"):
                found.add(node.attr)
    return found


def module_marks(tree: ast.Module) -> set[str]:
    return _marks(node.value for node in tree.body if isinstance(node, ast.Assign)
                  and any(isinstance(t, ast.Name) and t.id == "pytestmark" for t in node.targets))


def unmarked_process_tests(paths: Iterable[Path]) -> list[str]:
    """Every test (or module-level statement) among ``paths`` that starts processes without the graph marker."""
    modules = {path.stem: _Module(path) for path in paths}
    # (module stem, top-level name) -> why it starts processes; to a fixed point over helper references
    why: dict[tuple[str, str], str] = {}
    for stem, module in modules.items():
        for name, node in module.definitions.items():
            uses = module.direct_uses(_body_of(node))
            if uses:
                line, what = uses[0]
                why[(stem, name)] = f"{what} at line {line}"
    changed = True
    while changed:
        changed = False
        for stem, module in modules.items():
            for name, node in module.definitions.items():
                if (stem, name) in why:
                    continue
                for ref in sorted(module.referenced_names(node)):
                    if ref in module.definitions:
                        source = (stem, ref)
                    elif ref in module.imported and module.imported[ref][0] in modules:
                        source = module.imported[ref]
                    else:
                        continue
                    if source in why:
                        why[(stem, name)] = f"uses {source[0]}.{source[1]} ({why[source]})"
                        changed = True
                        break
    problems = []
    for stem, module in modules.items():
        where = module.path.relative_to(TESTS) if module.path.is_relative_to(TESTS) else module.path.name
        if "graph" in module_marks(module.tree):
            continue
        top_level = [n for n in module.tree.body if not isinstance(n, ast.Import | ast.ImportFrom)
                     and n.__class__ not in (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)]
        decorators = [d for n in module.definitions.values() for d in n.decorator_list]
        for line, what in module.direct_uses([*top_level, *decorators]):
            problems.append(f"{where}:{line}: module-level {what} without pytestmark = pytest.mark.graph")
        for name, node in module.definitions.items():
            if name.startswith("test") and (stem, name) in why and "graph" not in _marks(node.decorator_list):
                problems.append(f"{where}:{node.lineno}: {name} starts processes ({why[(stem, name)]}) "
                                f"without @pytest.mark.graph")
    return problems


def test_every_test_that_starts_processes_is_marked_graph() -> None:
    problems = unmarked_process_tests(sorted(TESTS.rglob("*.py")))
    assert not problems, "\n".join(problems)


def test_the_marker_check_sees_unmarked_process_tests(tmp_path: Path) -> None:
    """The check is not vacuous: direct, through a helper and a fixture, and across modules, an unmarked test is
    found; a marked one (on the test or the module) is not."""
    (tmp_path / "helpers_probe.py").write_text("")
    (tmp_path / "test_probe_a.py").write_text(
        "import subprocess\n"
        "import pytest\n"
        "from graph_helpers import Client\n\n"
        "def helper():\n    return subprocess.run(['true'])\n\n"
        "@pytest.fixture\ndef client():\n    return Client(3)\n\n"
        "def test_direct():\n    subprocess.run(['true'])\n\n"
        "def test_helper():\n    helper()\n\n"
        "def test_fixture(client):\n    pass\n\n"
        "@pytest.mark.graph\ndef test_marked():\n    helper()\n\n"
        "def test_pure(tmp_path: Client):\n    assert 1\n"
    )
    (tmp_path / "test_probe_b.py").write_text(
        "import rclpy\nfrom test_probe_a import helper\n\n"
        "def test_imported_helper():\n    helper()\n\n"
        "def test_rclpy():\n    rclpy.init()\n\n"
        "def test_pure():\n    assert 1\n"
    )
    (tmp_path / "test_probe_c.py").write_text(
        "import pytest\nfrom test_probe_a import helper\n\npytestmark = [pytest.mark.graph]\n\n"
        "def test_helper():\n    helper()\n"
    )
    (tmp_path / "test_probe_d.py").write_text("import os\n\nos.system('true')\n")
    problems = unmarked_process_tests(sorted(tmp_path.glob("*.py")))
    found = sorted(p.split(": ")[1].split(" ")[0] for p in problems)
    assert found == ["module-level", "test_direct", "test_fixture", "test_helper", "test_imported_helper",
                     "test_rclpy"], problems


def test_test_module_basenames_are_unique() -> None:
    """pytest's default import mode imports tests/core/test_x.py as `test_x` (the folders have no __init__.py,
    and pyproject.toml puts them on the path for the modules that import each other): two test_x.py in different
    folders would clash."""
    seen: dict[str, list[str]] = {}
    for path in sorted(TESTS.rglob("*.py")):
        seen.setdefault(path.stem, []).append(str(path.relative_to(TESTS)))
    assert not any((TESTS / d / "__init__.py").exists() for d in ("", "core", "graph"))
    clashes = {stem: paths for stem, paths in seen.items() if len(paths) > 1 and stem != "conftest"}
    assert not clashes, clashes
