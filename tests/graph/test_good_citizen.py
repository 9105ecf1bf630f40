"""Issue 22 over one real graph (2 fast workers, 200 steps, private domain 10x): the nodes' parameters through
their parameter services, /diagnostics, and a plan of more than 1000 candidates with a small call beside it."""

from __future__ import annotations

import math
import os
import signal
from collections.abc import Iterator
from typing import Any

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Point, Vector3
from graph_helpers import RECORDING_ROOT, Client, graph_env, reserved_domain
from incision_msgs_py.msg import GridSpec
from incision_msgs_py.srv import PlanIncision
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, ListParameters, SetParameters
from test_robustness import FEW, SCENE, request

from incision_planner.apps.local_graph import LocalGraph
from incision_planner.core.model import CandidateGrid
from incision_planner.ros import topics

pytestmark = pytest.mark.graph

DOMAIN = reserved_domain()
NODES = ("/planner", "/simulator_1", "/simulator_2", "/scorer")
#: a 2 mm grid over the paper's region: i in [5, 50], j in [5, 30] -> 46 x 26 = 1196 candidates
BIG = CandidateGrid(step=0.002, i_range=(5, 50), j_range=(5, 30))


@pytest.fixture(scope="module")
def graph(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[LocalGraph, Client]]:
    tmp = tmp_path_factory.mktemp("citizen")
    graph = LocalGraph(workers=2, log_dir=tmp / "logs", env=graph_env(DOMAIN),
                       planner_params=["steps:=200", RECORDING_ROOT, "min_free_bytes:=0", "write_report:=false"])
    graph.start()
    client = Client(DOMAIN, "citizen_client")
    try:
        client.wait_for_service()
        client.publish_scene(SCENE)
        client.wait_for_planner_scene()
        client.wait_for_workers({"/simulator_1", "/simulator_2"})
        yield graph, client
    finally:
        client.close()
        graph.stop()


def call_service(client: Client, srv: Any, name: str, request: Any) -> Any:
    service = client.node.create_client(srv, name)
    assert client.spin_until(service.service_is_ready, 30), f"{name} not available"
    future = service.call_async(request)
    assert client.spin_until(future.done, 30), f"{name}: no answer"
    return future.result()


def set_parameter(client: Client, node: str, name: str, value: Any) -> Any:
    """Set one parameter through the node's /set_parameters; its SetParametersResult."""
    if isinstance(value, bool):
        pv = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    elif isinstance(value, int):
        pv = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    elif isinstance(value, float):
        pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    else:
        pv = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    response = call_service(client, SetParameters, f"{node}/set_parameters",
                            SetParameters.Request(parameters=[Parameter(name=name, value=pv)]))
    return response.results[0]


def grid_request(grid: CandidateGrid) -> PlanIncision.Request:
    spec = GridSpec(origin=Point(x=grid.origin[0], y=grid.origin[1], z=grid.origin[2]),
                    axis_1=Vector3(x=grid.axis_1[0], y=grid.axis_1[1], z=grid.axis_1[2]),
                    axis_2=Vector3(x=grid.axis_2[0], y=grid.axis_2[1], z=grid.axis_2[2]), step=grid.step,
                    i_min=grid.i_range[0], i_max=grid.i_range[1], j_min=grid.j_range[0], j_max=grid.j_range[1])
    return PlanIncision.Request(use_grid=True, grid=spec)


def test_every_parameter_of_every_node_has_a_description(graph: tuple[LocalGraph, Client]) -> None:
    _, client = graph
    for node in NODES:
        names = call_service(client, ListParameters, f"{node}/list_parameters", ListParameters.Request()).result.names
        assert len(names) >= 3, node
        described = call_service(client, DescribeParameters, f"{node}/describe_parameters",
                                 DescribeParameters.Request(names=names)).descriptors
        undescribed = [d.name for d in described if not d.description.strip()]
        assert not undescribed, f"{node}: {undescribed}"


def test_sets_out_of_range_invalid_or_read_only_are_refused_with_a_reason(graph: tuple[LocalGraph, Client]) -> None:
    _, client = graph
    for node, name, value in (("/planner", "max_candidates", -5), ("/planner", "max_plans", 2),
                              ("/planner", "robot", "abb_irb120"), ("/simulator_1", "engine", "bogus"),
                              ("/scorer", "w_tau", -1.0), ("/simulator_1", "cache_plans", 0)):
        result = set_parameter(client, node, name, value)
        assert not result.successful and result.reason, (node, name, value)
    assert "engine" in set_parameter(client, "/simulator_1", "engine", "bogus").reason


def test_a_lowered_max_candidates_refuses_a_larger_grid(graph: tuple[LocalGraph, Client]) -> None:
    _, client = graph
    assert set_parameter(client, "/planner", "max_candidates", BIG.count - 1).successful
    response = client.call(grid_request(BIG), timeout_s=60)
    assert not response.success
    assert f"{BIG.count} candidates, more than max_candidates = {BIG.count - 1}" in response.message


def test_a_plan_of_over_1000_candidates_gets_every_score_and_a_small_call_beside_it_answers(
        graph: tuple[LocalGraph, Client]) -> None:
    _, client = graph
    assert BIG.count == 1196 >= 1000
    assert set_parameter(client, "/planner", "max_candidates", BIG.count).successful
    big = client.call_async(grid_request(BIG))
    small = client.call_async(request(FEW))
    assert client.spin_until(lambda: big.done() and small.done(), 600)
    few = small.result()
    assert few.success, few.message
    assert sorted(s.candidate_id for s in few.candidates) == [0, 1, 2, 3]
    feasible = [s for s in few.candidates if s.feasible]
    assert feasible and few.optimal_candidate_id == min(feasible, key=lambda s: s.f).candidate_id
    answer = big.result()
    assert answer.success, answer.message
    assert sorted(s.candidate_id for s in answer.candidates) == list(range(BIG.count))
    scored = [s for s in answer.candidates if s.feasible]
    assert scored and all(math.isfinite(s.f) for s in scored)
    assert answer.optimal_candidate_id == min(scored, key=lambda s: (s.f, s.candidate_id)).candidate_id


def diagnostics(client: Client, until: Any, timeout_s: float = 30.0) -> list[DiagnosticStatus]:
    """The statuses of /diagnostics (the latest per name) once ``until(statuses)`` holds."""
    latest: dict[str, DiagnosticStatus] = {}

    def take(msg: DiagnosticArray) -> None:
        for status in msg.status:
            latest[status.name] = status

    sub = client.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, take, topics.HEARTBEAT)
    try:
        assert client.spin_until(lambda: until(list(latest.values())), timeout_s), \
            [(s.name, s.level, s.message) for s in latest.values()]
    finally:
        client.node.destroy_subscription(sub)
    return list(latest.values())


def test_diagnostics_ok_then_a_stopped_worker_named(graph: tuple[LocalGraph, Client]) -> None:
    g, client = graph
    ok = DiagnosticStatus.OK[0] if isinstance(DiagnosticStatus.OK, bytes) else DiagnosticStatus.OK

    def level(s: DiagnosticStatus) -> int:
        return s.level[0] if isinstance(s.level, bytes) else int(s.level)

    def healthy(statuses: list[DiagnosticStatus]) -> bool:
        names = {s.name for s in statuses}
        return {"incision_planner: planner", "incision_planner: scorer", "incision_planner: simulator_1",
                "incision_planner: simulator_2"} <= names and sum("/simulator_" in s.name for s in statuses) >= 2 \
            and all(level(s) == ok for s in statuses)

    statuses = diagnostics(client, healthy)
    assert {s.hardware_id for s in statuses} >= {"/planner", "/scorer", "/simulator_1", "/simulator_2"}
    worker = g.process("simulator_2").popen
    os.kill(worker.pid, signal.SIGSTOP)
    try:
        diagnostics(client, lambda ss: any("/simulator_2" in s.name and level(s) > ok and s.hardware_id == "/planner"
                                           for s in ss))
    finally:
        os.kill(worker.pid, signal.SIGCONT)


@pytest.mark.parametrize(("exe", "param", "named"), [("planner", "robot:=abb_irb120", "abb_irb120"),
                                                      ("planner", "scene_file:=/nonexistent/scene", "scene_file"),
                                                      ("simulator", "engine:=bogus", "engine")])
def test_a_bad_value_at_start_up_is_one_line_and_exit_code_2(tmp_path: Any, exe: str, param: str,
                                                              named: str) -> None:
    import subprocess

    from incision_planner.apps.local_graph import executable

    env = {**os.environ, **graph_env(DOMAIN)}
    done = subprocess.run([str(executable(exe)), "--ros-args", "-p", param], env=env, capture_output=True,
                          text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr + done.stdout
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and named in last, done.stderr
