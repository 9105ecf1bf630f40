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
