"""SROS2: the generated policy allows exactly the topic table, the roles match the nodes' code, the keystore
script creates every enclave with that policy, and the launch file starts each process in its enclave with
security enforced. (No sros2 and no DDS-Security plugins in the PyPI wheels: the keystore and an enforced graph
are not run here; the ros2 CLI is replaced by a recorder of its calls.)
"""

from __future__ import annotations

import ast
import importlib.util
import os
import subprocess
import sys
import types
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest

from incision_planner.ros import security, topics

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "ros_ws" / "src" / "incision_planner"
LAUNCH_FILE = PACKAGE / "launch" / "planner.launch.py"
# The tables' names as the policy of the root namespace has them (fully qualified).
TABLE_TOPICS = {topics.qualified(t.name) for t in topics.TOPICS}
TABLE_SERVICES = {topics.qualified(s.name) for s in topics.SERVICES}


def grants(profile: ET.Element) -> dict[str, set[str]]:
    """{"publish"|"subscribe"|"reply"|"request": names} that one policy profile allows."""
    found: dict[str, set[str]] = {"publish": set(), "subscribe": set(), "reply": set(), "request": set(),
                                  "execute": set(), "call": set()}
    for group in profile:
        for permission, value in group.attrib.items():
            assert value == "ALLOW", (group.tag, permission, value)
            found[permission] |= {(item.text or "") for item in group}
    return found


def profiles(tree: ET.ElementTree) -> dict[tuple[str, str], dict[str, set[str]]]:
    """{(enclave path, node name): grants} of a policy document."""
    root = tree.getroot()
    assert root.tag == "policy" and root.get("version") == "0.2.0"
    return {(enclave.get("path", ""), profile.get("node", "")): grants(profile)
            for enclave in root.iter("enclave") for profile in enclave.iter("profile")}


@pytest.fixture(scope="module")
def policy(tmp_path_factory: pytest.TempPathFactory) -> ET.ElementTree:
    """The policy as the keystore script writes it (the module's command line, read back from disk)."""
    path = tmp_path_factory.mktemp("sros2") / "policy.xml"
    security.main(["--workers", "3", "--output", str(path)])
    return ET.parse(path)


def test_policy_lists_exactly_the_topic_table(policy: ET.ElementTree) -> None:
    every_node = set(security.NODE_PUBLISHES) | set(security.NODE_SUBSCRIBES)
    topics_allowed, services_allowed = set(), set()
    for granted in profiles(policy).values():
        topics_allowed |= granted["publish"] | granted["subscribe"]
        services_allowed |= granted["reply"] | granted["request"]
    assert topics_allowed - every_node == TABLE_TOPICS
    assert services_allowed - set(security.NODE_SERVICES) == TABLE_SERVICES
    actions_allowed = set().union(*(g["execute"] | g["call"] for g in profiles(policy).values()))
    assert actions_allowed == {topics.qualified(s.name) for s in topics.SERVICES if s.action} == {
        topics.qualified(topics.ACTION)}


# The design: which roles each node of each enclave plays (the recorders read every row besides).
NODE_ROLES = {
    ("planner", "planner"): {topics.PLANNER}, ("recorder", "planner_recorder"): {topics.RECORDER},
    ("simulator", "simulator_1"): {topics.SIMULATOR}, ("simulator", "simulator_2"): {topics.SIMULATOR},
    ("simulator", "simulator_3"): {topics.SIMULATOR}, ("scorer", "scorer"): {topics.SCORER},
    ("recorder", "rosbag2_recorder"): {topics.RECORDER}, ("client", "plan_client"): {topics.CLIENT},
    ("client", "bag_replay"): {topics.CLIENT}, ("viewer", "rviz"): {topics.VIEWER},
    ("viewer", "foxglove_bridge"): {topics.VIEWER},
}
RECORDERS = {"planner_recorder", "rosbag2_recorder"}


def test_each_node_gets_its_roles_and_nothing_else(policy: ET.ElementTree) -> None:
    by_node = profiles(policy)
    assert set(by_node) == {(security.enclave_path(kind), node) for kind, node in NODE_ROLES}
    for (kind, node), roles in NODE_ROLES.items():
        granted = by_node[security.enclave_path(kind), node]
        for row in topics.TOPICS:
            name = topics.qualified(row.name)
            assert (name in granted["publish"]) == bool(roles & set(row.publishers)), (node, name)
            recorded = node in RECORDERS and row.recorded  # a recorder reads every recorded row
            assert (name in granted["subscribe"]) == (recorded or bool(roles & set(row.subscribers))), (node, name)
        for service in topics.SERVICES:
            serve, use = ("execute", "call") if service.action else ("reply", "request")
            name = topics.qualified(service.name)
            assert (name in granted[serve]) == bool(roles & set(service.servers)), (node, name)
            assert (name in granted[use]) == bool(roles & set(service.clients)), (node, name)
        # What rclpy gives every node: logging, parameter events, its parameter services.
        assert set(security.NODE_PUBLISHES) <= granted["publish"] and "~/get_parameters" in granted["reply"]
    # Nobody but the planning station may publish a scene, nobody but the planner hand out jobs.
    scene_writers = {n for n, g in by_node.items()
                     if g["publish"] & {topics.qualified(t.name) for t in topics.SCENE_INPUTS}}
    assert {path for path, _ in scene_writers} == {security.enclave_path("client")}
    assert {n for (_, n), g in by_node.items() if topics.qualified(topics.JOBS) in g["publish"]} == {"planner"}


def test_a_namespaced_policy_is_the_same_under_the_namespace(tmp_path: Path) -> None:
    """Issue 22: ``--namespace /or2``: the enclaves under ``/or2``, every profile in ``/or2``, every name of the
    tables under ``/or2`` (what every rclpy node uses, and the table's absolute names, stay absolute), else the
    root policy's grants."""
    path = tmp_path / "policy.xml"
    security.main(["--workers", "3", "--output", str(path), "--namespace", "/or2/"])
    tree = ET.parse(path)
    assert {p.get("ns") for p in tree.getroot().iter("profile")} == {"/or2"}
    root_profiles = profiles(security.policy(3))
    common = set(security.NODE_PUBLISHES) | set(security.NODE_SUBSCRIBES) | set(security.NODE_SERVICES)
    common |= {row.name for row in topics.TOPICS if row.name.startswith("/")}  # absolute by design: /diagnostics
    moved = {(enclave.removeprefix("/or2"), node): {k: {n if n in common else n.removeprefix("/or2") for n in v}
                                                    for k, v in granted.items()}
             for (enclave, node), granted in profiles(tree).items()}
    assert moved == root_profiles
    for (enclave, _), granted in profiles(tree).items():
        assert enclave.startswith("/or2/incision_planner/")
        assert all(n in common or n.startswith("/or2/") for names in granted.values() for n in names)
    assert security.enclave_path("recorder", "/or2") == "/or2/incision_planner/recorder"
    assert security.enclave_path("recorder") == "/incision_planner/recorder"


def test_bad_role_and_worker_count_are_refused() -> None:
    with pytest.raises(ValueError, match="roles: unknown"):
        security.access(["janitor"])
    with pytest.raises(ValueError, match="workers"):
        security.enclaves(0)


# ---- the roles against the nodes' code ----

NODE_MODULES = {  # ros/diagnostics.py: each of them publishes /diagnostics through it
    topics.PLANNER: ("ros/planner_node.py", "ros/plan_outputs.py", "ros/scene_inputs.py", "ros/diagnostics.py"),
    topics.SIMULATOR: ("ros/simulator_node.py", "ros/diagnostics.py"),
    topics.SCORER: ("ros/scorer_node.py", "ros/diagnostics.py"),
}


def topic_constants(node: ast.AST) -> set[str]:
    """Topic names that ``topics.NAME`` references under an AST node stand for (SCENE_INPUTS expanded)."""
    names: set[str] = set()
    for sub in ast.walk(node):
        if isinstance(sub, ast.Attribute) and isinstance(sub.value, ast.Name) and sub.value.id == "topics":
            if sub.attr == "SCENE_INPUTS":
                names |= {t.name for t in topics.SCENE_INPUTS}
            elif isinstance(value := getattr(topics, sub.attr), str):  # a name (relative)
                names.add(value)
    return names


def calls(tree: ast.AST, method: str) -> list[ast.Call]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)
            and n.func.attr == method]


def used_by_code(role: str) -> tuple[set[str], set[str]]:
    """(published, subscribed) topics of a role's modules: create_publisher/create_subscription arguments, and
    the topics of a ``for`` loop whose body subscribes (the planner subscribes from a list)."""
    published, subscribed = set(), set()
    for module in NODE_MODULES[role]:
        tree = ast.parse((PACKAGE / "incision_planner" / module).read_text())
        for call in calls(tree, "create_publisher"):
            published |= topic_constants(call)
        for call in calls(tree, "create_subscription"):
            subscribed |= topic_constants(call)
        for loop in (n for n in ast.walk(tree) if isinstance(n, ast.For)):
            if any(calls(statement, "create_subscription") for statement in loop.body):
                subscribed |= topic_constants(loop.iter)
    return published, subscribed


@pytest.mark.parametrize("role", sorted(NODE_MODULES))
def test_table_roles_are_what_the_nodes_create(role: str) -> None:
    published, subscribed = used_by_code(role)
    assert published == {t.name for t in topics.TOPICS if role in t.publishers}
    assert subscribed == {t.name for t in topics.TOPICS if role in t.subscribers}


def test_every_topic_and_service_the_code_creates_is_in_the_tables() -> None:
    """A name used by create_publisher/subscription/service/client anywhere in the package must be a row, or the
    enforced graph would deny it (a new topic outside TOPICS, a new service outside SERVICES)."""
    used: dict[str, str] = {}
    for path in sorted((PACKAGE / "incision_planner").rglob("*.py")):
        tree = ast.parse(path.read_text())
        for method in ("create_publisher", "create_subscription", "create_service", "create_client"):
            for call in calls(tree, method):
                used |= dict.fromkeys(topic_constants(call), str(path.relative_to(PACKAGE)))
    rows = {t.name for t in topics.TOPICS} | {s.name for s in topics.SERVICES}
    outside = {name: where for name, where in used.items() if name not in rows}
    assert not outside, f"not in topics.TOPICS / topics.SERVICES (so not in the SROS2 policy): {outside}"
    assert topics.SERVICE in used and topics.JOBS in used


def test_every_row_has_a_publisher_and_a_reader() -> None:
    for row in topics.TOPICS:
        assert row.publishers and set(row.publishers) <= set(topics.ROLES), row.name
        assert set(row.subscribers) <= set(topics.ROLES), row.name  # the recorder reads every row anyway


# ---- the keystore script, with a stand-in for the ros2 CLI ----

def run_keystore_script(tmp_path: Path, *args: str) -> tuple[Path, list[str]]:
    """scripts/sros2_keystore.sh KEYSTORE *args with a stand-in ``ros2`` that logs its calls: (keystore, calls)."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    log = tmp_path / "ros2.log"
    fake = bin_dir / "ros2"
    fake.write_text(f'#!/bin/sh\necho "$@" >> {log}\n[ "$2" = create_keystore ] && mkdir -p "$3"\nexit 0\n')
    fake.chmod(0o755)
    keystore = tmp_path / "sros2" / "keystore"
    env = dict(os.environ, PATH=f"{bin_dir}{os.pathsep}{os.environ['PATH']}", PYTHON=sys.executable,
               PYTHONPATH=os.pathsep.join([str(PACKAGE), os.environ.get("PYTHONPATH", "")]))
    subprocess.run([str(ROOT / "scripts" / "sros2_keystore.sh"), str(keystore), *args], env=env, check=True,
                   capture_output=True, text=True)
    return keystore, log.read_text().splitlines()


@pytest.mark.graph
def test_keystore_script_creates_every_enclave_with_the_policy(tmp_path: Path) -> None:
    keystore, lines = run_keystore_script(tmp_path, "4")
    policy_path = tmp_path / "sros2" / "policy.xml"
    expected = [e.path for e in security.enclaves(4)]
    assert lines[0] == f"security create_keystore {keystore}"
    assert lines[1:] == [line for path in expected for line in (f"security create_enclave {keystore} {path}",
                                                               f"security create_permission {keystore} {path} "
                                                               f"{policy_path}")]
    assert profiles(ET.parse(policy_path)) == profiles(security.policy(4))


@pytest.mark.graph
def test_keystore_script_takes_the_namespace(tmp_path: Path) -> None:
    keystore, lines = run_keystore_script(tmp_path, "2", "/or2")
    policy_path = tmp_path / "sros2" / "policy_or2.xml"
    expected = [e.path for e in security.enclaves(2, "/or2")]
    assert all(path.startswith("/or2/incision_planner/") for path in expected)
    assert lines[1:] == [
        line for path in expected for line in (f"security create_enclave {keystore} {path}",
                                               f"security create_permission {keystore} {path} {policy_path}")]
    assert profiles(ET.parse(policy_path)) == profiles(security.policy(2, "/or2"))


# ---- the launch file, imported with stand-ins for launch / launch_ros (not in the PyPI wheels) ----

class Recorded:
    """Stand-in for a launch action: keeps its arguments."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.args, self.kwargs = args, kwargs


class Configuration:
    def __init__(self, name: str) -> None:
        self.name = name

    def perform(self, context: dict[str, str]) -> str:
        return context[self.name]


class Context(dict[str, str]):
    """Stand-in for the launch context: the launch configurations (the arguments, and ``ros_namespace`` of a
    PushRosNamespace around the file)."""

    @property
    def launch_configurations(self) -> dict[str, str]:
        return self


def load_launch_file(monkeypatch: pytest.MonkeyPatch, path: Path = LAUNCH_FILE,
                     extra_actions: tuple[str, ...] = ("SetEnvironmentVariable",)) -> types.ModuleType:
    """The launch file ``path`` imported with the launch API replaced by recorders (no ROS install needed);
    ``extra_actions``: the ``launch.actions`` it uses besides DeclareLaunchArgument and OpaqueFunction."""
    stubs = {
        "launch": {"LaunchDescription": Recorded},
        "launch.actions": {"DeclareLaunchArgument": Recorded, "OpaqueFunction": Recorded,
                           **{action: Recorded for action in extra_actions}},
        "launch.substitutions": {"LaunchConfiguration": Configuration},
        "launch_ros": {},
        "launch_ros.actions": {"Node": Recorded},
        "ament_index_python": {},
        "ament_index_python.packages": {"get_package_share_directory": lambda package: f"/share/{package}"},
    }
    for name, attributes in stubs.items():
        module = types.ModuleType(name)
        module.__dict__.update(attributes)
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location(path.stem.replace(".", "_"), path)
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def launched(monkeypatch: pytest.MonkeyPatch, **arguments: str) -> list[Recorded]:
    description = load_launch_file(monkeypatch).generate_launch_description()
    (entities,) = description.args
    defaults = {a.args[0]: a.kwargs["default_value"] for a in entities if "default_value" in a.kwargs}
    (opaque,) = [a for a in entities if "function" in a.kwargs]
    return opaque.kwargs["function"](Context({**defaults, **arguments}))


def test_launch_secure_passes_each_process_its_enclave(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    actions = launched(monkeypatch, secure="true", keystore=str(tmp_path), workers="3")
    environment = {a.args[0]: a.args[1] for a in actions if len(a.args) == 2}
    assert environment == {"ROS_SECURITY_ENABLE": "true", "ROS_SECURITY_STRATEGY": "Enforce",
                           "ROS_SECURITY_KEYSTORE": str(tmp_path)}
    nodes = [a.kwargs for a in actions if "executable" in a.kwargs]
    by_name = {n["name"]: n for n in nodes}
    policy_nodes = {node: path for path, node in profiles(security.policy(3))}
    assert set(by_name) == {"planner", "scorer", "simulator_1", "simulator_2", "simulator_3"}
    for name, node in by_name.items():
        # The enclave named on the command line is the one whose policy profile has this node's name.
        assert node["ros_arguments"] == ["--log-level", "info", "--enclave", policy_nodes[name]], name
    # The environment is set before any node starts.
    assert max(k for k, a in enumerate(actions) if len(a.args) == 2) < min(
        k for k, a in enumerate(actions) if "executable" in a.kwargs)


def test_launch_default_is_unsecured_and_secure_needs_a_keystore(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ROS_SECURITY_KEYSTORE", raising=False)
    actions = launched(monkeypatch)
    assert all(a.kwargs.get("ros_arguments") == ["--log-level", "info"] for a in actions) and len(actions) == 4
    with pytest.raises(RuntimeError, match="keystore"):
        launched(monkeypatch, secure="true")
