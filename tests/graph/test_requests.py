"""What a call may ask of a running planner (issue 14: bag_dir confinement, request bounds; issue 13: defects 2,
3, 4, 7): one short graph (1 worker, 200 steps) that must survive every refused call (each call checks that its
processes are alive; the first and the last refusal tests then plan an ordinary call). The policies themselves are
tested without ROS in tests/test_request_bounds.py."""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from graph_helpers import Client
from incision_msgs_py.srv import PlanIncision
from test_robustness import SCENE, Feeder, request, start_graph, stop_graph

from incision_planner.apps.local_graph import LocalGraph
from incision_planner.core.model import CandidateGrid
from incision_planner.ros import topics
from incision_planner.ros.convert import array_to_cloud, array_to_pose_array

pytestmark = pytest.mark.graph  # every test here starts the local graph or nodes

INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
#: bounds small enough that the test's scene messages pass them by little: the built-in forbidden cloud has
#: 4005 points, its path 361 poses
MAX_CLOUD_POINTS, MAX_PATH_POSES = 5000, 400
ONE = (8,)  # one candidate of the paper grid (feasible at 200 steps)


@dataclass
class RequestsGraph:
    graph: LocalGraph
    client: Client
    feeder: Feeder
    root: Path  # the planner's recording root
    tmp: Path

    def call(self, req: PlanIncision.Request, timeout_s: float = 120.0) -> PlanIncision.Response:
        response = self.client.call(req, timeout_s=timeout_s)
        self.graph.check_alive()
        return response

    def assert_serves(self) -> None:
        """The planner still answers an ordinary call."""
        response = self.call(request(ONE))
        assert response.success, response.message


@pytest.fixture(scope="module")
def planner(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RequestsGraph]:
    tmp = tmp_path_factory.mktemp("requests")
    root = tmp / "root"
    graph, client = start_graph(tmp, planner=[f"bag_dir:={root}", "write_report:=false",
                                              f"max_cloud_points:={MAX_CLOUD_POINTS}",
                                              f"max_path_poses:={MAX_PATH_POSES}"])
    try:
        feeder = Feeder(graph, client)
        feeder.scene()
        yield RequestsGraph(graph, client, feeder, root, tmp)
    finally:
        stop_graph(graph, client)


def grid_request(**fields: Any) -> PlanIncision.Request:
    """A grid request: the paper's grid (eq 28) with some GridSpec fields replaced."""
    paper = CandidateGrid()
    req = PlanIncision.Request(use_grid=True)
    g = req.grid
    g.origin.x, g.origin.y, g.origin.z = paper.origin
    g.axis_1.x, g.axis_1.y, g.axis_1.z = paper.axis_1
    g.axis_2.x, g.axis_2.y, g.axis_2.z = paper.axis_2
    g.step = paper.step
    g.i_min, g.i_max = paper.i_range
    g.j_min, g.j_max = paper.j_range
    for name, value in fields.items():
        if name.startswith("axis_1"):
            setattr(g.axis_1, name[-1], value)
        else:
            setattr(g, name, value)
    return req


# ---------------------------------------------------------------------------------------------- issue 13
def test_defect2_int32_grid_span_refused(planner: RequestsGraph) -> None:
    """A GridSpec spanning the int32 range (2^64 candidates, 32 GiB of indices) killed the planner."""
    response = planner.call(grid_request(i_min=INT32_MIN, i_max=INT32_MAX, j_min=INT32_MIN, j_max=INT32_MAX),
                            timeout_s=60)
    assert not response.success
    assert response.message == ("request.grid: 18446744073709551616 candidates, more than max_candidates = "
                                "10000")
    planner.assert_serves()


def test_defect4_million_candidate_grid_refused(planner: RequestsGraph) -> None:
    """A 1000 x 1000 grid was accepted (1.3 GB, the planner blocked, later calls went unanswered)."""
    response = planner.call(grid_request(i_min=1, i_max=1000, j_min=1, j_max=1000), timeout_s=60)
    assert not response.success
    assert response.message == "request.grid: 1000000 candidates, more than max_candidates = 10000"


def test_defect7_overflowing_grid_names_request_grid(planner: RequestsGraph) -> None:
    """A grid whose points overflow (axis 1e308) was refused as "candidates: non-finite coordinates"."""
    response = planner.call(grid_request(axis_1y=1e308, step=1.0), timeout_s=60)
    assert not response.success
    assert response.message.startswith("request.grid: its points overflow"), response.message


def test_defect3_burst_of_30_calls_all_answered(planner: RequestsGraph) -> None:
    """30 calls fired at once from one client: only 12 were answered (the service's request queue kept rclpy's
    depth 10, so the burst overwrote calls the planner had not taken yet; their callers waited forever). Every
    call must be taken and answered. The calls are ones the planner refuses at once (a NaN candidate), so the
    burst meets the queue, not the workers' pace (calls waiting for a plan slot are tests/graph/test_graph.py's)."""
    # The caller's side must hold the burst's answers too: rclpy's default client queue keeps 10, and the planner
    # answers these refusals faster than a spinning client takes them (reliable, keep-last: the 11th overwrites
    # an answer not yet taken; 16 of 30 arrived once).
    client = planner.client.node.create_client(PlanIncision, topics.SERVICE, qos_profile=topics.service_qos(100))
    assert planner.client.spin_until(client.service_is_ready, 30)
    futures = [client.call_async(request((), extra=[(math.nan, 0.0, 0.0)])) for _ in range(30)]
    planner.client.spin_until(lambda: all(f.done() for f in futures), 60)
    planner.graph.check_alive()
    answered = [f.result() for f in futures if f.done()]
    assert len(answered) == 30
    assert all(not r.success and r.message.startswith("request.candidates") for r in answered), \
        {r.message for r in answered}


# ---------------------------------------------------------------------------------------------- issue 14
def test_bag_dir_confined_to_the_recording_root(planner: RequestsGraph) -> None:
    """Absolute, `..`, `~` and a symlink out of the root are refused naming request.bag_dir, nothing is created
    outside the root; a relative name inside it records there."""
    planner.root.mkdir(parents=True, exist_ok=True)
    target = planner.tmp / "symlink_target"
    target.mkdir()
    (planner.root / "link_out").symlink_to(target)
    home_probe = f"~/incision_requests_probe_{os.getpid()}"
    escapes = [str(planner.tmp / "outside" / "abs"), "../outside", home_probe, "link_out/bags"]
    for name in escapes:
        response = planner.call(request(ONE, record=True, bag_dir=name))
        assert not response.success, name
        assert response.message.startswith("request.bag_dir: "), response.message
    assert not (planner.tmp / "outside").exists()
    assert not any(target.iterdir())
    assert not Path(home_probe).expanduser().exists()

    response = planner.call(request(ONE, record=True, bag_dir="team_a/case_1"))
    assert response.success, response.message
    bag = Path(response.bag_path)
    assert bag.parent == planner.root.resolve() / "team_a" / "case_1"
    assert (bag / "metadata.yaml").is_file()


def test_request_bounds_refused_by_the_planner(planner: RequestsGraph) -> None:
    """Each bound refuses one more than it allows, naming the field or topic and the parameter; the planner
    keeps serving."""
    response = planner.call(request(ONE, extra=[SCENE.candidates.points[0]] * 10_000))
    assert response.message == "request.candidates: 10001 candidates, more than max_candidates = 10000"

    frame = SCENE.frame_id
    cloud = np.resize(SCENE.forbidden, (MAX_CLOUD_POINTS + 1, 3))
    planner.feeder.publish(topics.SCENE_FORBIDDEN, array_to_cloud(cloud, frame, dtype=np.float64))
    response = planner.call(request(ONE))
    assert response.message == (f"{topics.qualified(topics.SCENE_FORBIDDEN)}: {MAX_CLOUD_POINTS + 1} points, more "
                                f"than max_cloud_points = {MAX_CLOUD_POINTS}")
    planner.feeder.scene()

    path = np.resize(SCENE.path_poses, (MAX_PATH_POSES + 1, 7))
    planner.feeder.publish(topics.SCENE_PATH, array_to_pose_array(path, frame))
    response = planner.call(request(ONE))
    assert response.message == (f"{topics.qualified(topics.SCENE_PATH)}: {MAX_PATH_POSES + 1} poses, more than "
                                f"max_path_poses = {MAX_PATH_POSES}")
    planner.feeder.scene()
    planner.assert_serves()
