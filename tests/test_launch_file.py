"""The launch file's arguments (issue 22): declared (read from its source: ``launch`` is not on PyPI) and what they
do (the file run with test_security's stand-ins for launch / launch_ros)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from test_security import launched, profiles

from incision_planner.ros import security

LAUNCH_FILE = Path(__file__).resolve().parent.parent / "ros_ws/src/incision_planner/launch/planner.launch.py"


def declared_arguments() -> dict[str, str]:
    """{argument name: default value} of every ``DeclareLaunchArgument`` of the launch file (a default that is
    not a literal as its source text)."""
    tree = ast.parse(LAUNCH_FILE.read_text())
    found: dict[str, str] = {}
    for call in ast.walk(tree):
        if isinstance(call, ast.Call) and getattr(call.func, "id", "") == "DeclareLaunchArgument":
            name = call.args[0]
            assert isinstance(name, ast.Constant)
            default = next((k.value for k in call.keywords if k.arg == "default_value"), None)
            found[name.value] = default.value if isinstance(default, ast.Constant) else ast.unparse(default or name)
    return found


def test_launch_file_declares_the_graph_arguments() -> None:
    arguments = declared_arguments()
    assert set(arguments) == {"workers", "namespace", "params_file", "log_level", "secure", "keystore"}
    # Without arguments the graph is today's: the root namespace, config/'s parameters only, info logs.
    assert arguments["namespace"] == "" and arguments["params_file"] == "" and arguments["log_level"] == "info"
    assert arguments["workers"] == "2" and arguments["secure"] == "false"


def test_launch_file_uses_every_argument_it_declares() -> None:
    text = LAUNCH_FILE.read_text()
    for name in declared_arguments():
        assert f'LaunchConfiguration("{name}")' in text, f"{name} is declared but never read"


def test_launch_namespace_params_file_and_log_level(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Every node in the namespace, with config/'s YAML then ``params_file``, at ``log_level``; secured, its
    enclave is the namespaced policy's (the stand-ins of test_security for launch / launch_ros)."""
    extra = tmp_path / "site.yaml"
    actions = launched(monkeypatch, namespace="/or2", params_file=str(extra), log_level="debug", secure="true",
                       keystore=str(tmp_path))
    nodes = {a.kwargs["name"]: a.kwargs for a in actions if "executable" in a.kwargs}
    policy_nodes = {node: path for path, node in profiles(security.policy(2, "/or2"))}
    for name, node in nodes.items():
        assert node["namespace"] == "/or2"
        assert node["parameters"] == [f"/share/incision_planner/config/{node['executable']}.yaml", str(extra)]
        assert node["ros_arguments"] == ["--log-level", "debug", "--enclave", policy_nodes[name]]


def test_launch_relative_namespace_goes_under_a_pushed_one(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    actions = launched(monkeypatch, namespace="or2", ros_namespace="/site", secure="true", keystore=str(tmp_path))
    planner = next(a.kwargs for a in actions if a.kwargs.get("name") == "planner")
    assert planner["namespace"] == "or2"  # launch_ros puts it under the pushed /site
    assert planner["ros_arguments"][-1] == "/site/or2/incision_planner/planner"


def test_launch_without_namespace_is_the_root_graph(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ROS_SECURITY_KEYSTORE", raising=False)
    for node in (a.kwargs for a in launched(monkeypatch) if "executable" in a.kwargs):
        assert node["namespace"] is None and len(node["parameters"]) == 1
