"""Two complete graphs (planner + 1 simulator + scorer each) in two namespaces of ONE DDS domain (issue 22).

Both plan at once (200 steps, 4 candidates each, recorded): each answer comes from its own planner (its session's
results, its own candidates), no name of one graph is on the other's, each scorer ranks only its own plan, each
recorder is in its graph's namespace and records the names as they are on the graph; a parameter file keyed
``/**/planner:`` reaches a namespaced planner; a plan bag's scene replays into another namespace.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from graph_helpers import RECORDING_ROOT, Client, graph_env, reserved_domain
from incision_msgs_py.msg import PlannerSession, PlanScores, RolloutResult
from incision_msgs_py.srv import PlanIncision
from rcl_interfaces.srv import GetParameters
from test_robustness import request

from incision_planner.apps.local_graph import LocalGraph, executable
from incision_planner.bag.reader import bag_info
from incision_planner.ros import topics

pytestmark = pytest.mark.graph  # starts two local graphs

DOMAIN = reserved_domain()  # one domain for both graphs: only their namespaces keep them apart
NAMESPACES = ("/or_a", "/or_b")
CANDIDATES = {"/or_a": (0, 1, 2, 3), "/or_b": (20, 21, 22, 23)}  # of the built-in grid: different per graph
PLANNER = ["steps:=200", "write_report:=false", RECORDING_ROOT]  # no report: the bag is what is checked
MAX_PLANS_A = 3  # from a parameter file keyed /**/planner:, for /or_a's planner only (the default is 8)


@dataclass
class Graph:
    """One namespaced graph and a client in its namespace, with what the client heard."""

    namespace: str
    graph: LocalGraph
    client: Client
    sessions: list[PlannerSession] = field(default_factory=list)
    results: list[RolloutResult] = field(default_factory=list)
    scores: list[PlanScores] = field(default_factory=list)

    def __post_init__(self) -> None:
        node = self.client.node
        node.create_subscription(PlannerSession, topics.PLANNER_SESSION, self.sessions.append, topics.LATCHED)
        node.create_subscription(RolloutResult, topics.RESULTS, self.results.append, topics.RESULTS_QOS)
        node.create_subscription(PlanScores, topics.SCORES, self.scores.append, topics.PLAN_SCENE_QOS)


@pytest.fixture(scope="module")
def graphs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Graph]]:
    params = tmp_path_factory.mktemp("params") / "or_a.yaml"
    params.write_text(f"/**/planner:\n  ros__parameters:\n    max_plans: {MAX_PLANS_A}\n")
    started: dict[str, Graph] = {}
    try:
        for ns in NAMESPACES:
            logs = tmp_path_factory.mktemp(f"logs_{ns.strip('/')}")
            graph = LocalGraph(workers=1, log_dir=logs, planner_params=PLANNER, simulator_params=["engine:=fast"],
                               env=graph_env(DOMAIN), namespace=ns,
                               params_file=str(params) if ns == "/or_a" else "")
            graph.start()
            started[ns] = Graph(ns, graph, Client(DOMAIN, "ns_client", namespace=ns))
        yield started
    finally:
        for g in started.values():
            g.client.close()
            codes = g.graph.stop()
            assert all(code == 0 for code in codes.values()), f"{g.namespace}: unclean stop {codes}"


@pytest.fixture(scope="module")
def answers(graphs: dict[str, Graph], tmp_path_factory: pytest.TempPathFactory) -> dict[str, PlanIncision.Response]:
    """Both graphs' plans, called at once."""
    from incision_planner.core.scene import builtin_scene

    scene = builtin_scene()
    for g in graphs.values():
        g.client.publish_scene(scene)
    for g in graphs.values():
        g.client.wait_for_planner_scene()
        g.client.wait_for_workers({f"{g.namespace}/simulator_1"})  # a worker is named by its full name
        g.client.wait_for_service()
    bags = {ns: tmp_path_factory.mktemp(f"bags_{ns.strip('/')}") for ns in NAMESPACES}
    futures = {ns: g.client.call_async(request(CANDIDATES[ns], record=True, bag_dir=str(bags[ns])))
               for ns, g in graphs.items()}
    for ns, g in graphs.items():  # each client spins its own context: the other's call goes on meanwhile
        assert g.client.spin_until(futures[ns].done, 300), f"{ns}: no answer"
    done = {ns: f.result() for ns, f in futures.items()}
    for ns, g in graphs.items():
        assert done[ns].success, f"{ns}: {done[ns].message}"
        g.client.wait_for_recording(done[ns].plan_id)
        g.client.spin_until(lambda g=g: bool(g.sessions), 10)
    return done


def test_each_answer_comes_from_its_own_planner(graphs: dict[str, Graph], answers) -> None:
    sessions = {ns: {s.session_id for s in g.sessions} for ns, g in graphs.items()}
    assert all(len(s) == 1 for s in sessions.values()) and sessions["/or_a"] != sessions["/or_b"]
    for ns, g in graphs.items():
        answer = answers[ns]
        assert len(answer.candidates) == len(CANDIDATES[ns])
        asked = {(p.x, p.y, p.z) for p in request(CANDIDATES[ns]).candidates}
        assert g.results, f"{ns}: no rollout result heard"
        for result in g.results:  # only its own planner's session, plan and candidates
            assert result.session_id in sessions[ns] and result.plan_id == answer.plan_id
            assert (result.point.x, result.point.y, result.point.z) in asked


def test_each_scorer_ranks_only_its_own_plan(graphs: dict[str, Graph], answers) -> None:
    for ns, g in graphs.items():
        # interim rankings carry only the candidates scored since the last one: the complete one carries all
        assert g.client.spin_until(lambda g=g: any(s.complete for s in g.scores), 30.0)
        assert {s.plan_id for s in g.scores} == {answers[ns].plan_id}
        assert len([s for s in g.scores if s.complete][-1].candidates) == len(CANDIDATES[ns])


def test_no_name_of_one_graph_is_on_the_other(graphs: dict[str, Graph], answers) -> None:
    node = graphs["/or_a"].client.node
    names = {name for name, _ in node.get_topic_names_and_types()}
    services = {name for name, _ in node.get_service_names_and_types()}
    absolute = {t.name for t in topics.TOPICS if t.name.startswith("/")}  # shared by design: /diagnostics
    ours = {topics.qualified(t.name) for t in topics.TOPICS if t.name not in absolute}
    ours |= {topics.qualified(s.name) for s in topics.SERVICES}
    for ns in NAMESPACES:
        # the graph's topics, each under its namespace
        assert {topics.qualified(t.name, ns) for t in topics.TOPICS if t.name not in topics.BAG_ONLY} <= names
        assert topics.qualified(topics.SERVICE, ns) in services
        assert f"{ns}/planner_recorder/record" in services
    assert not ours & (names | services), "a graph name in the root namespace"
    # every name but the ecosystem's is under one of the namespaces, the same under each
    own = {ns: {n.removeprefix(ns) for n in names | services if n.startswith(f"{ns}/")} for ns in NAMESPACES}
    assert own["/or_a"] == own["/or_b"]
    assert all(n.startswith(NAMESPACES) or n in ("/rosout", "/parameter_events", *absolute) for n in names)


def test_each_recorder_is_in_its_namespace(graphs: dict[str, Graph], answers) -> None:
    node = graphs["/or_b"].client.node
    nodes = set(node.get_node_names_and_namespaces())
    for ns in NAMESPACES:
        assert {("planner", ns), ("planner_recorder", ns), ("scorer", ns), ("simulator_1", ns)} <= nodes
    assert not {n for n, ns in nodes if ns == "/"} & {"planner", "planner_recorder", "scorer", "simulator_1"}
    for ns, answer in answers.items():  # its bag: the names as they are on its graph
        bag_names = {t.name for t in bag_info(Path(answer.bag_path)).topics}
        assert bag_names == {topics.bag_topic(t.name, ns) for t in topics.RECORDED}
        assert f"{ns}/incision_planner/input/scene/forbidden" in bag_names


def test_a_wildcard_parameter_file_reaches_a_namespaced_planner(graphs: dict[str, Graph], answers) -> None:
    for ns, expected in (("/or_a", MAX_PLANS_A), ("/or_b", 8)):
        client = graphs[ns].client
        service = client.node.create_client(GetParameters, "planner/get_parameters")  # resolved in ns
        assert client.spin_until(service.service_is_ready, 30), f"{ns}/planner/get_parameters"
        future = service.call_async(GetParameters.Request(names=["max_plans"]))
        assert client.spin_until(future.done, 30)
        assert future.result().values[0].integer_value == expected, ns


def test_a_plan_bags_scene_replays_into_another_namespace(graphs: dict[str, Graph], answers,
                                                           tmp_path: Path) -> None:
    """``replay --scene`` of /or_a's bag (``/or_a/incision_planner/input/scene/*``) with ``-r __ns:=/or_c``
    publishes ``/or_c/scene/*``: the recorded namespace is replaced by the replayer's."""
    listener = Client(DOMAIN, "ns_listener", namespace="/or_c")
    heard: dict[str, list[object]] = {}
    try:
        for topic in topics.SCENE_INPUTS[:3]:  # the bag holds these three (the client published no candidates)
            heard[topic.name] = []
            listener.node.create_subscription(topic.type, topic.name, heard[topic.name].append, topic.qos)
        replay = subprocess.Popen([str(executable("replay")), answers["/or_a"].bag_path, "--scene",
                                   "--wait-subscribers", "1", "--wait-timeout", "30", "--hold", "1",
                                   "--ros-args", "-r", "__ns:=/or_c"],
                                  env={**os.environ, **graph_env(DOMAIN)}, stderr=subprocess.PIPE)
        try:
            assert listener.spin_until(lambda: all(heard.values()), 60), {n: len(m) for n, m in heard.items()}
            assert replay.wait(timeout=60) == 0
        finally:
            if replay.poll() is None:
                replay.kill()
            stderr = replay.communicate()[1]
        assert b"topics not in bag" not in stderr
    finally:
        listener.close()
