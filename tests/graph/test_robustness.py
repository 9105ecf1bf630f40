"""Robustness of the ROS graph end to end: bad scenes, failing workers, many callers, recording faults.

Real node processes over DDS (localhost, private domains, :class:`LocalGraph`), small plans (200 steps of the
built-in scene with a few candidates, about 0.3 s per rollout with the reference engine) so the module stays
short. Every scene message is followed by a wait until the planner's log says it received it, so a call never
races the scene it is meant to see.
"""

from __future__ import annotations

import math
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import Point, Pose, PoseArray
from graph_helpers import RECORDING_ROOT, BackgroundNode, Client, graph_env, private_domain
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from incision_msgs_py.msg import PlannerSession, RolloutJob, RolloutResult, WorkerStatus
from incision_msgs_py.srv import PlanIncision
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import PointCloud2, PointField

from incision_planner.apps.local_graph import LocalGraph
from incision_planner.apps.rescore import rescore_bag
from incision_planner.core.model import Outcome
from incision_planner.core.scene import builtin_scene
from incision_planner.ros import topics
from incision_planner.ros.convert import array_to_cloud, array_to_pose_array
from incision_planner.ros.messages import set_sets

pytestmark = pytest.mark.graph  # every test here starts the local graph or nodes

STEPS = 200
# No free-space floor: the full-disk test fills a 4 MB tmpfs to see the real ENOSPC reported (the floor, 1 GiB by
# default, would refuse the bag first; tests/test_request_bounds.py holds it).
PLANNER = [f"steps:={STEPS}", RECORDING_ROOT, "min_free_bytes:=0"]
SIMULATOR = ["engine:=reference"]
SCENE = builtin_scene()
#: a few candidates of the paper's grid (all feasible at 200 steps)
FEW = (8, 14, 20, 27)


# ---------------------------------------------------------------------------------------------- helpers
def request(ids: Sequence[int] = FEW, extra: Sequence[Sequence[float]] = (), **fields: Any) -> PlanIncision.Request:
    """A request for some candidates of the built-in grid (and extra points)."""
    points = [SCENE.candidates.points[k] for k in ids] + [np.asarray(p, dtype=float) for p in extra]
    req = PlanIncision.Request(**fields)
    req.candidates = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in points]
    return req


def log_text(graph: LocalGraph, name: str = "planner") -> str:
    return (graph.log_dir / f"{name}.log").read_text(errors="replace")


def log_count(graph: LocalGraph, pattern: str, name: str = "planner") -> int:
    return len(re.findall(pattern, log_text(graph, name), re.MULTILINE))


def wait_for(condition: Callable[[], bool], timeout_s: float, what: str, client: Client | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return
        if client is not None:
            client.executor.spin_once(timeout_sec=0.05)
        else:
            time.sleep(0.05)
    if not condition():
        raise TimeoutError(f"{what} not within {timeout_s} s")


class Feeder:
    """Publishes scene messages to the planner and waits until its log shows each one was received."""

    def __init__(self, graph: LocalGraph, client: Client) -> None:
        self.graph, self.client = graph, client

    def publish(self, topic: str, msg: Any, timeout_s: float = 60.0) -> None:
        pattern = rf"received {re.escape(topics.qualified(topic))}$"  # the planner logs the name on the graph
        before = log_count(self.graph, pattern)
        self.client.publish(topic, msg)
        wait_for(lambda: log_count(self.graph, pattern) > before, timeout_s, f"the planner receiving {topic}",
                 self.client)

    def scene(self, forbidden: Any = None, path: Any = None, tumour: Any = None) -> None:
        """The built-in scene (float64 clouds), with any of its messages replaced."""
        frame = SCENE.frame_id
        self.publish(topics.SCENE_FORBIDDEN,
                     forbidden if forbidden is not None else array_to_cloud(SCENE.forbidden, frame, dtype=np.float64))
        self.publish(topics.SCENE_TUMOUR,
                     tumour if tumour is not None else array_to_cloud(SCENE.tumour_cloud, frame, dtype=np.float64))
        self.publish(topics.SCENE_PATH, path if path is not None else array_to_pose_array(SCENE.path_poses, frame))


def scores_of(response: PlanIncision.Response) -> list[tuple]:
    """Everything a plan's answer says about each candidate, for bit-for-bit comparisons (NaN-safe)."""
    def bits(x: float) -> Any:
        return "nan" if math.isnan(x) else float(x).hex()

    return [(s.candidate_id, tuple(s.index), s.point.x, s.point.y, s.point.z, s.reason, bits(s.f), bits(s.f_f),
             bits(s.f_delta), bits(s.f_kappa), bits(s.kappa_max), bits(s.kappa_mean)) for s in response.candidates]


def assert_same_answer(got: PlanIncision.Response, want: PlanIncision.Response) -> None:
    assert got.success and want.success, (got.message, want.message)
    assert scores_of(got) == scores_of(want)
    assert got.optimal_candidate_id == want.optimal_candidate_id
    assert float(got.f).hex() == float(want.f).hex()


def start_graph(tmp: Path, workers: int = 1, planner: Sequence[str] = (), simulator: Sequence[str] = ()) -> tuple[
        LocalGraph, Client]:
    domain = private_domain()
    graph = LocalGraph(workers=workers, log_dir=tmp / "logs", planner_params=[*PLANNER, *planner],
                       simulator_params=[*SIMULATOR, *simulator], env=graph_env(domain))
    graph.start()
    try:
        client = Client(domain, f"robustness_client_{domain}")
        client.wait_for_service()
    except BaseException:
        graph.stop()
        raise
    return graph, client


def stop_graph(graph: LocalGraph, client: Client | None) -> None:
    try:
        if client is not None:
            client.close()
    finally:
        graph.stop()


# ---------------------------------------------------------------------------------------------- bad scenes
@dataclass
class BadSceneGraph:
    graph: LocalGraph
    client: Client
    feeder: Feeder
    no_tumour: PlanIncision.Response  # the first plan: empty forbidden cloud, no tumour published yet
    baseline: PlanIncision.Response  # the built-in scene, candidates FEW

    def call(self, req: PlanIncision.Request | None = None, timeout_s: float = 300.0) -> PlanIncision.Response:
        response = self.client.call(req if req is not None else request(), timeout_s=timeout_s)
        self.graph.check_alive()
        return response


@pytest.fixture(scope="module")
def bad(tmp_path_factory: pytest.TempPathFactory) -> Iterator[BadSceneGraph]:
    """One graph (1 worker) for the scene-validation tests; it must survive all of them."""
    graph, client = start_graph(tmp_path_factory.mktemp("bad_scenes"))
    try:
        feeder = Feeder(graph, client)
        # No tumour has ever been published to this planner, and the forbidden region is empty.
        feeder.publish(topics.SCENE_FORBIDDEN, array_to_cloud(np.zeros((0, 3)), SCENE.frame_id))
        feeder.publish(topics.SCENE_PATH, array_to_pose_array(SCENE.path_poses, SCENE.frame_id))
        no_tumour = client.call(request(), timeout_s=300)
        feeder.scene()
        baseline = client.call(request(), timeout_s=300)
        assert baseline.success, baseline.message
        yield BadSceneGraph(graph, client, feeder, no_tumour, baseline)
    finally:
        stop_graph(graph, client)


def test_no_tumour_disables_f_delta_and_an_empty_forbidden_cloud_is_valid(bad: BadSceneGraph) -> None:
    answer = bad.no_tumour
    assert answer.success, answer.message
    assert "F_delta disabled" in answer.message and "F_f = 0" in answer.message
    assert len(answer.candidates) == len(FEW)
    assert all(s.f_f == 0.0 and s.f_delta == 0.0 for s in answer.candidates)
    assert "F_delta disabled" in log_text(bad.graph)


def raw_cloud(fields: Sequence[tuple[str, int, int]], data: bytes, *, width: int, height: int = 1,
              point_step: int, row_step: int | None = None, big: bool = False,
              frame: str = SCENE.frame_id) -> PointCloud2:
    msg = PointCloud2()
    msg.header.frame_id = frame
    msg.height, msg.width = height, width
    msg.fields = [PointField(name=n, offset=o, datatype=d, count=1) for n, o, d in fields]
    msg.is_bigendian = big
    msg.point_step = point_step
    msg.row_step = width * point_step if row_step is None else row_step
    msg.data = data
    return msg


F32 = PointField.FLOAT32
XYZ32 = (("x", 0, F32), ("y", 4, F32), ("z", 8, F32))
POINTS = SCENE.forbidden.astype(np.float32)
N = len(POINTS)


def _path(poses: np.ndarray, frame: str = SCENE.frame_id) -> PoseArray:
    return array_to_pose_array(poses, frame)


def _zero_quaternion() -> PoseArray:
    msg = _path(SCENE.path_poses)
    msg.poses[5].orientation.x = msg.poses[5].orientation.y = msg.poses[5].orientation.z = 0.0
    msg.poses[5].orientation.w = 0.0
    return msg


def _jump() -> np.ndarray:
    poses = SCENE.path_poses.copy()
    poses[100:, 0] += 0.05  # a 5 cm jump between pose 99 and pose 100
    return poses


BAD_SCENES = {
    # name: (topic, message, field named, words of the reason)
    "cloud_without_z": (topics.SCENE_FORBIDDEN, lambda: raw_cloud(XYZ32[:2], POINTS[:, :2].tobytes(), width=N,
                        point_step=8), "forbidden.fields", "no 'z' field"),
    "integer_x": (topics.SCENE_FORBIDDEN, lambda: raw_cloud((("x", 0, PointField.INT32), *XYZ32[1:]),
                  POINTS.tobytes(), width=N, point_step=12), "forbidden.fields[0] ('x').datatype",
                  "is not FLOAT32 (7) or FLOAT64 (8)"),
    "float16_like_tumour": (topics.SCENE_TUMOUR, lambda: raw_cloud((*XYZ32[:2], ("z", 8, PointField.UINT16)),
                            POINTS.tobytes(), width=N, point_step=12), "tumour.fields[2] ('z').datatype", "UINT16"),
    "short_point_step": (topics.SCENE_FORBIDDEN, lambda: raw_cloud(XYZ32, POINTS.tobytes(), width=N,
                         point_step=8, row_step=12 * N), "forbidden.point_step", "< offset + size of 'z'"),
    "short_row_step": (topics.SCENE_FORBIDDEN, lambda: raw_cloud(XYZ32, POINTS.tobytes(), width=N, point_step=12,
                       row_step=12 * N - 1), "forbidden.row_step", "< width * point_step"),
    "data_too_long": (topics.SCENE_FORBIDDEN, lambda: raw_cloud(XYZ32, POINTS.tobytes() + b"\0" * 5, width=N,
                      point_step=12), "forbidden.data", f"length {12 * N + 5} != row_step * height"),
    "data_too_short": (topics.SCENE_TUMOUR, lambda: raw_cloud(XYZ32, POINTS[:10].tobytes(), width=11,
                       point_step=12), "tumour.data", "length 120 != row_step * height"),
    "tumour_in_another_frame": (topics.SCENE_TUMOUR, lambda: array_to_cloud(SCENE.tumour_cloud, "camera"),
                                "tumour.header.frame_id", "'camera' differs from"),
    "path_in_another_frame": (topics.SCENE_PATH, lambda: _path(SCENE.path_poses, "world"),
                              "path.header.frame_id", "'world' differs from"),
    "empty_path": (topics.SCENE_PATH, lambda: PoseArray(header=_path(SCENE.path_poses).header), "path.poses",
                   "empty"),
    "one_pose": (topics.SCENE_PATH, lambda: _path(SCENE.path_poses[:1]), "path.poses", "only 1 pose"),
    "zero_quaternion": (topics.SCENE_PATH, _zero_quaternion, "path.poses[5].orientation", "zero quaternion"),
    "nan_pose": (topics.SCENE_PATH, lambda: _path(np.where(np.arange(7) == 2, np.nan, SCENE.path_poses)),
                 "path.poses[0].position.z", "non-finite"),
    "poses_too_far_apart": (topics.SCENE_PATH, lambda: _path(_jump()), "path.poses[100]",
                            "too far apart for the step size"),
    # the placement check (issue 24): a part where a frame mistake puts it, named with the likely cause
    "tumour_out_of_the_tool_s_reach": (topics.SCENE_TUMOUR, lambda: array_to_cloud(
        SCENE.tumour_cloud + [0.0, 0.0, 0.5], SCENE.frame_id, dtype=np.float64), "tumour",
        "scene looks misplaced: the tumour is"),
    "forbidden_cloud_out_of_the_tool_s_reach": (topics.SCENE_FORBIDDEN, lambda: array_to_cloud(
        SCENE.forbidden + [0.0, 0.6, 0.0], SCENE.frame_id, dtype=np.float64), "forbidden",
        "scene looks mirrored: the forbidden regions are out of the tool's reach of the path"),
    "region_field_not_an_integer": (topics.SCENE_FORBIDDEN, lambda: array_to_cloud(
        SCENE.forbidden, SCENE.frame_id, extra_fields={"region": np.zeros(len(SCENE.forbidden), np.float32)}),
        "forbidden.fields[3] ('region').datatype", "is not an integer type"),
}


@pytest.mark.parametrize("case", sorted(BAD_SCENES))
def test_a_bad_scene_gets_an_error_naming_the_field(bad: BadSceneGraph, case: str) -> None:
    topic, make, field, words = BAD_SCENES[case]
    bad.feeder.scene()
    bad.feeder.publish(topic, make())
    try:
        answer = bad.call()
        assert not answer.success
        assert answer.message.startswith(f"{field}: "), answer.message
        assert words in answer.message, answer.message
        assert not answer.candidates and answer.plan_id == ""
        assert f"PlanIncision rejected: {answer.message}" in log_text(bad.graph)  # and logged
    finally:
        bad.feeder.scene()
    assert_same_answer(bad.call(), bad.baseline)  # the planner is fine afterwards


def test_bad_candidates_are_named(bad: BadSceneGraph) -> None:
    bad.feeder.scene()
    answer = bad.call(request(ids=(1,), extra=[(0.5, math.inf, 0.2)]))
    assert not answer.success and answer.message.startswith("request.candidates[1].y: non-finite"), answer.message
    region = PoseArray()
    region.header.frame_id = "camera"
    region.poses = [Pose()]
    bad.feeder.publish(topics.SCENE_CANDIDATES, region)
    answer = bad.call(PlanIncision.Request())  # no candidates in the request: the candidates topic is used
    assert not answer.success and answer.message.startswith("candidates.header.frame_id: 'camera' differs")
    bad.feeder.publish(topics.SCENE_CANDIDATES, PoseArray(header=region.header))
    answer = bad.call(PlanIncision.Request())
    assert not answer.success and answer.message.startswith("candidates.poses: empty"), answer.message


def _layouts() -> dict[str, PointCloud2]:
    frame = SCENE.frame_id
    forbidden = SCENE.forbidden  # float64: every layout below carries exactly these numbers
    rows = 5  # 4005 = 5 x 801
    assert len(forbidden) % rows == 0
    intensity = np.arange(len(forbidden), dtype=np.float32)
    return {
        "big_endian": array_to_cloud(forbidden, frame, dtype=np.float64, big_endian=True),
        "organised": array_to_cloud(forbidden, frame, dtype=np.float64, height=rows),
        "organised_big_endian_padded_with_extras": array_to_cloud(
            forbidden, frame, dtype=np.float64, height=rows, big_endian=True, row_padding=3, point_padding=5,
            extra_fields={"intensity": intensity}, field_order=["intensity", "z", "x", "y"]),
    }


@pytest.mark.parametrize("layout", ["big_endian", "organised", "organised_big_endian_padded_with_extras"])
def test_every_cloud_layout_plans_like_the_plain_one(bad: BadSceneGraph, layout: str) -> None:
    bad.feeder.scene(forbidden=_layouts()[layout])
    answer = bad.call()
    assert_same_answer(answer, bad.baseline)
    assert answer.dropped_points == 0


def test_nan_points_are_dropped_and_counted(bad: BadSceneGraph) -> None:
    holes = SCENE.forbidden.copy()
    nan_rows = np.insert(holes, [0, 100, 2000, 4005], np.array([[np.nan, 0, 0], [0, np.inf, 0], [0, 0, -np.inf],
                                                                [np.nan] * 3]), axis=0)
    tumour = np.vstack([SCENE.tumour_cloud, [[np.nan, np.nan, np.nan]]])
    bad.feeder.scene(forbidden=array_to_cloud(nan_rows, SCENE.frame_id, dtype=np.float64),
                     tumour=array_to_cloud(tumour, SCENE.frame_id, dtype=np.float64))
    answer = bad.call()
    assert_same_answer(answer, bad.baseline)  # the same points once the holes are dropped
    assert answer.dropped_points == 5
    assert "forbidden: dropped 4 non-finite point(s)" in answer.message
    assert "tumour: dropped 1 non-finite point(s)" in answer.message
    bad.feeder.scene()


def test_non_unit_quaternions_are_normalised(bad: BadSceneGraph) -> None:
    poses = SCENE.path_poses.copy()
    poses[::3, 3:] *= 2.0  # a power of two: normalising gives back exactly the same unit quaternions
    bad.feeder.scene(path=_path(poses))
    answer = bad.call()
    assert_same_answer(answer, bad.baseline)
    assert f"path: normalised {len(poses[::3])} non-unit quaternion(s)" in answer.message
    bad.feeder.scene()


def test_candidates_out_of_reach_are_excluded_as_unreachable(bad: BadSceneGraph) -> None:
    bad.feeder.scene()
    answer = bad.call(request(ids=(20,), extra=[(2.5, 0.0, 0.4), (-0.3, 1.2, 0.3)]))
    assert answer.success, answer.message
    reasons = [Outcome(s.reason) for s in answer.candidates]
    assert reasons == [Outcome.FEASIBLE, Outcome.UNREACHABLE, Outcome.UNREACHABLE]
    assert all("reach" in s.reason_text for s in answer.candidates[1:])
    assert answer.optimal_candidate_id == 0


# Garbage as a publisher on the wire can send it: any field values of the right ROS types. A valid layout
# with up to three things broken (so every check is reached), its data random bytes (NaN, Inf, 1e300, ...) or
# plausible points (then the plan runs).
MUTATIONS = ("drop_field", "rename_field", "datatype", "count", "offset", "point_step", "row_step", "data_length",
             "extra_field", "duplicate_field", "width", "height", "frame")


@st.composite
def garbage_cloud(draw: st.DrawFn) -> PointCloud2:
    datatype = draw(st.sampled_from([PointField.FLOAT32, PointField.FLOAT64]))
    size = 4 if datatype == PointField.FLOAT32 else 8
    width, height = draw(st.integers(0, 30)), draw(st.integers(1, 3))
    fields = [PointField(name=a, offset=k * size, datatype=datatype, count=1) for k, a in enumerate("xyz")]
    point_step = 3 * size
    frame = SCENE.frame_id
    broken = draw(st.lists(st.sampled_from(MUTATIONS), max_size=3, unique=True))
    index = st.integers(0, 2)
    u32 = st.one_of(st.integers(0, 64), st.integers(0, 2**32 - 1))
    if "drop_field" in broken:
        del fields[draw(index)]
    if "rename_field" in broken and fields:
        fields[0].name = draw(st.sampled_from(["", "X", "intensity", "y", "xyz"]))
    if "datatype" in broken and fields:
        fields[-1].datatype = draw(st.integers(0, 255))
    if "count" in broken and fields:
        fields[0].count = draw(u32)
    if "offset" in broken and fields:
        fields[draw(st.integers(0, len(fields) - 1))].offset = draw(u32)
    if "extra_field" in broken:
        fields.insert(draw(st.integers(0, len(fields))), PointField(
            name=draw(st.sampled_from(["intensity", "rgb", ""])), offset=draw(u32), datatype=draw(st.integers(0, 9)),
            count=draw(st.integers(0, 2))))
    if "duplicate_field" in broken and fields:
        fields.append(PointField(name=fields[0].name, offset=fields[0].offset, datatype=fields[0].datatype, count=1))
    if "point_step" in broken:
        point_step = draw(u32)
    row_step = width * point_step % 2**32
    if "row_step" in broken:
        row_step = draw(u32)
    length = row_step * height
    if "width" in broken:
        width = draw(u32)
    if "height" in broken:
        height = draw(st.integers(0, 2**32 - 1))
    if "data_length" in broken or length > 4096:
        length = draw(st.integers(0, 600))
    if "frame" in broken:
        frame = draw(st.sampled_from(["", "camera", "base_link "]))
    big = draw(st.booleans())
    if draw(st.booleans()) or not length:
        data = draw(st.binary(min_size=length, max_size=length))
    else:  # plausible coordinates near the patient
        values = draw(hnp.arrays(np.float64, (length + 7) // 8, elements=st.floats(-1.0, 1.0)))
        packed = values.astype(">f8" if big else "<f8") if datatype == PointField.FLOAT64 else values.astype(
            ">f4" if big else "<f4")
        data = (packed.tobytes() * 2)[:length]
    msg = PointCloud2(height=height, width=width, fields=fields, is_bigendian=big, point_step=point_step,
                      row_step=row_step, is_dense=draw(st.booleans()))
    msg.data = data
    msg.header.frame_id = frame
    return msg


@st.composite
def garbage_path(draw: st.DrawFn) -> PoseArray:
    values = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-2.0, 2.0))
    rows = draw(st.lists(st.lists(values, min_size=7, max_size=7), max_size=6))
    msg = PoseArray()
    msg.header.frame_id = draw(st.sampled_from([SCENE.frame_id, "", "world"]))
    for row in rows:
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = row[:3]
        pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = row[3:]
        msg.poses.append(pose)
    return msg


@settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(st.one_of(st.tuples(st.just(topics.SCENE_FORBIDDEN), garbage_cloud()),
                 st.tuples(st.just(topics.SCENE_TUMOUR), garbage_cloud()),
                 st.tuples(st.just(topics.SCENE_PATH), garbage_path())))
def test_garbage_never_crashes_the_planner(bad: BadSceneGraph, case: tuple[str, Any]) -> None:
    topic, msg = case
    bad.feeder.publish(topic, msg)
    answer = bad.call(request(ids=(20,)))
    # Refused: an error naming the input it is about, by its field ("forbidden: ...", decoding) or by its topic
    # ("/scene/forbidden: ...", a size bound). Planned: a garbage path may leave no candidate feasible (the answer
    # then says so, with the exclusions), which is an answer, not an input error.
    if not answer.success and not answer.message.startswith("no feasible candidate (excluded: "):
        assert re.match(r"(/scene/)?(forbidden|tumour|path)[.:\[ ]", answer.message), answer.message
    bad.feeder.publish(topic, {topics.SCENE_FORBIDDEN: lambda: array_to_cloud(SCENE.forbidden, SCENE.frame_id,
                                                                               dtype=np.float64),
                               topics.SCENE_TUMOUR: lambda: array_to_cloud(SCENE.tumour_cloud, SCENE.frame_id,
                                                                            dtype=np.float64),
                               topics.SCENE_PATH: lambda: _path(SCENE.path_poses)}[topic]())


def test_after_garbage_a_good_scene_plans_as_before(bad: BadSceneGraph) -> None:
    bad.feeder.scene()
    assert_same_answer(bad.call(), bad.baseline)
    bad.graph.check_alive()


def test_an_unwritable_bag_directory_is_reported_and_the_plan_still_answers(bad: BadSceneGraph, tmp_path: Path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("a file where the bag directory should be")
    bad.feeder.scene()
    answer = bad.call(request(record=True, bag_dir=str(blocker / "bags")))
    assert_same_answer(answer, bad.baseline)
    assert answer.bag_path == ""
    assert "not recorded: cannot create bag directory" in answer.message and "Not a directory" in answer.message
    assert "not recorded" in log_text(bad.graph)


# ---------------------------------------------------------------------------------------------- worker faults
# kind of malformed result -> what the planner's log says about it
# short_k_c: a 3-value k_c beside four full sets of STEPS values does not split into 5 sets of steps_done.
MALFORMED = {"short_k_c": f"set_values: {3 + 4 * STEPS} values for 5 sets x steps_done = {STEPS}",
             "wrong_point": "point: does not match",
             "nan_kappa": "k_kappa: non-finite", "unknown_reason": "reason: unknown value 77",
             "feasible_too_short": f"steps_done: {STEPS // 2} for a feasible rollout",
             "failed": "rollout failed: ValueError('fake')"}


class FakeWorker(BackgroundNode):
    """A simulator stand-in in this process: heartbeats like a worker, answers every job addressed to it with a
    malformed result (cycling through ``kinds``) at once."""

    def __init__(self, domain: int, name: str = "fake_worker", kinds: Sequence[str] = tuple(MALFORMED)) -> None:
        super().__init__(domain, name)
        self.worker = self.node.get_fully_qualified_name()
        self.kinds = list(kinds)
        self.jobs: list[RolloutJob] = []
        self._lock = threading.Lock()
        self.status = self.node.create_publisher(WorkerStatus, topics.WORKER_STATUS, topics.HEARTBEAT)
        self.results = self.node.create_publisher(RolloutResult, topics.RESULTS, topics.RESULTS_QOS)
        self.job_sub = self.node.create_subscription(RolloutJob, topics.JOBS, self._on_job, topics.STREAM)
        self.session_id = ""  # the planner session it serves, as a worker does
        self.node.create_subscription(PlannerSession, topics.PLANNER_SESSION,
                                      lambda msg: setattr(self, "session_id", msg.session_id), topics.LATCHED)
        self.node.create_timer(0.2, self._heartbeat)
        self.start()

    def _heartbeat(self) -> None:
        self.status.publish(WorkerStatus(worker=self.worker, queued=0, busy=False, session_id=self.session_id))

    def ready(self) -> bool:
        """Matched with the planner (jobs, heartbeats) and the scorer (results)."""
        return (self.job_sub.get_publisher_count() >= 1 and self.status.get_subscription_count() >= 1
                and self.results.get_subscription_count() >= 2)

    def _on_job(self, job: RolloutJob) -> None:
        if job.worker != self.worker:
            return
        with self._lock:
            kind = self.kinds[len(self.jobs) % len(self.kinds)]
            self.jobs.append(job)
        msg = RolloutResult(plan_id=job.plan_id, job_id=job.job_id, worker=self.worker, candidate_id=job.candidate_id,
                            session_id=job.session_id)
        msg.index = list(job.index)
        msg.point = job.point
        msg.reason = int(Outcome.FEASIBLE)
        msg.steps_done = STEPS
        sets = {"k_c": [0.0] * STEPS, "k_tau": [0.0] * STEPS, "k_a": [0.0] * STEPS, "k_delta": [0.0] * STEPS,
                "k_kappa": [1.5] * STEPS}
        if kind == "short_k_c":
            sets["k_c"] = [0.0] * 3
        elif kind == "wrong_point":  # well-formed, but for another point: the scorer must not rank it either
            msg.point = Point(x=job.point.x + 0.01, y=job.point.y, z=job.point.z)
        elif kind == "nan_kappa":
            sets["k_kappa"] = [math.nan] * STEPS
        elif kind == "unknown_reason":
            msg.reason = 77
        elif kind == "feasible_too_short":
            msg.steps_done = STEPS // 2
            sets = {name: values[: STEPS // 2] for name, values in sets.items()}
        elif kind == "failed":  # what a real worker sends when its rollout raised
            msg.reason = int(Outcome.NOT_EVALUATED)
            msg.reason_text = "rollout failed: ValueError('fake')"
            msg.steps_done = 0
            sets = {name: [] for name in sets}
        set_sets(msg, sets)
        self.results.publish(msg)

def test_malformed_results_are_rejected_and_rerun_elsewhere(tmp_path: Path) -> None:
    """One real worker and a fake one that answers every job at once with a malformed result (always idle, so
    it has room first): every malformed result is rejected and its job re-run on the real worker, and the plan
    equals the plan without the fake worker, bit for bit. The scorer ranks no malformed result either."""
    graph, client = start_graph(tmp_path)
    fake = None
    try:
        feeder = Feeder(graph, client)
        feeder.scene()
        clean = client.call(request(ids=range(12)), timeout_s=300)
        assert clean.success, clean.message
        fake = FakeWorker(int(graph.env["ROS_DOMAIN_ID"]))
        wait_for(fake.ready, 60, "the fake worker matching the graph")
        time.sleep(1.0)  # a few heartbeats: the planner knows the fake worker
        answer = client.call(request(ids=range(12)), timeout_s=300)
        graph.check_alive()
        assert_same_answer(answer, clean)
        assert len(fake.jobs) >= 3, f"the fake worker got {len(fake.jobs)} jobs"
        log = log_text(graph)
        assert log.count(f"malformed result from {fake.worker}") == len(fake.jobs)
        for kind in fake.kinds[:len(fake.jobs)]:
            assert MALFORMED[kind] in log, kind
        assert "re-assigned to /simulator_1" in log
    finally:
        if fake is not None:
            fake.close()
        stop_graph(graph, client)


def test_a_candidate_that_fails_everywhere_fails_the_plan_in_bounded_time(tmp_path: Path) -> None:
    """Only a worker whose every run fails: after max_attempts runs the plan fails naming the candidate and the
    worker's error, instead of retrying forever."""
    graph, client = start_graph(tmp_path, workers=0, planner=["max_attempts:=3"])
    fake = None
    try:
        Feeder(graph, client).scene()
        fake = FakeWorker(int(graph.env["ROS_DOMAIN_ID"]), kinds=["failed"])
        wait_for(fake.ready, 60, "the fake worker matching the graph")
        time.sleep(1.0)
        started = time.monotonic()
        answer = client.call(request(ids=(3, 4)), timeout_s=120)
        assert time.monotonic() - started < 60
        assert not answer.success
        assert re.search(r"candidate [0-9] \[-1, -1\] failed 3 times \(max_attempts\); last: "
                         r"/fake_worker: reason: a worker cannot report not_evaluated: rollout failed: "
                         r"ValueError\('fake'\)", answer.message), answer.message
    finally:
        if fake is not None:
            fake.close()
        stop_graph(graph, client)


# ---------------------------------------------------------------------------------------------- many callers
def grid_request(**fields: Any) -> PlanIncision.Request:
    """A 2 x 3 sub-grid of the paper's grid through the request's grid spec."""
    req = PlanIncision.Request(use_grid=True, **fields)
    g = req.grid
    g.origin.x, g.origin.y, g.origin.z = -0.29, -0.0944, 0.75
    g.axis_1.y, g.axis_2.z, g.step = 1.0, 1.0, 0.01
    g.i_min, g.i_max, g.j_min, g.j_max = 4, 5, 2, 4
    return req


def weights_request() -> PlanIncision.Request:
    req = request(ids=(2, 20, 33), override_weights=True)
    req.weights.w_x, req.weights.w_tau, req.weights.w_a, req.weights.w_delta = 5.0, 1.0, 0.3, 0.002
    return req


REQUESTS: dict[str, Callable[[], PlanIncision.Request]] = {"few": request, "grid": grid_request,
                                                           "weights": weights_request}
SHIFTED = SCENE.path_poses + np.array([0.0, 0.0, 0.003, 0.0, 0.0, 0.0, 0.0])  # the second scene: path 3 mm up


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS")


def plans_taken(graph: LocalGraph) -> int:
    """Plans that have taken their scene: started, or waiting in line for a slot."""
    found = re.findall(r"plan (plan_\S+): (?:\d+ candidates, \d+ forbidden points|waiting for a slot)",
                       log_text(graph))
    return len(set(found))


def test_ten_concurrent_calls_with_two_scenes_each_equal_the_single_call(tmp_path: Path) -> None:
    """Single calls first (three requests x two scenes; the first request planned twice: bit-identical). Then ten
    clients, each its own node and context, call at once: five while scene 1 is current, five more after scene
    2 replaced it, while the first five are still running (a call plans the scene current when it was made).
    Every answer equals its single-call answer bit for bit; a second round of ten does not grow the planner."""
    graph, client = start_graph(tmp_path, workers=2)
    callers: list[Client] = []
    try:
        feeder = Feeder(graph, client)
        paths = {"scene_1": _path(SCENE.path_poses), "scene_2": _path(SHIFTED)}
        single: dict[tuple[str, str], PlanIncision.Response] = {}
        for scene, path in paths.items():
            feeder.scene(path=path)
            for name, make in REQUESTS.items():
                single[scene, name] = client.call(make(), timeout_s=300)
                assert single[scene, name].success, single[scene, name].message
        again = client.call(request(), timeout_s=300)  # scene 2 again: the same bits
        assert_same_answer(again, single["scene_2", "few"])
        assert scores_of(single["scene_1", "few"]) != scores_of(single["scene_2", "few"])  # two scenes indeed

        domain = int(graph.env["ROS_DOMAIN_ID"])
        callers = [Client(domain, f"caller_{k}") for k in range(10)]
        for caller in callers:
            caller.wait_for_service()
        planner_pid = graph.process("planner").popen.pid

        def round_of_ten(record_dir: Path | None) -> None:
            names = [list(REQUESTS)[k % len(REQUESTS)] for k in range(10)]
            scenes = ["scene_1"] * 5 + ["scene_2"] * 5
            answers: dict[int, Any] = {}
            with ThreadPoolExecutor(max_workers=10) as pool:
                futures = {}
                for wave in (0, 1):
                    feeder.scene(path=paths[scenes[5 * wave]])
                    taken = plans_taken(graph) + 5
                    for k in range(5 * wave, 5 * wave + 5):
                        req = REQUESTS[names[k]]()
                        if record_dir is not None and k in (0, 7):
                            req.record, req.bag_dir = True, str(record_dir)
                        futures[k] = pool.submit(callers[k].call, req, 600.0)
                    # the five calls have taken their snapshot of the scene before it changes
                    wait_for(lambda: plans_taken(graph) >= taken, 120, "five plans started")  # noqa: B023
                for k, future in futures.items():
                    answers[k] = future.result(timeout=900)
            graph.check_alive()
            for k, answer in answers.items():
                assert_same_answer(answer, single[scenes[k], names[k]])
                if record_dir is not None and k in (0, 7):  # its bag holds its plan: re-scored, the same bits
                    callers[k].wait_for_recording(answer.plan_id)
                    rescored = {row["candidate_id"]: row["F"] for row in rescore_bag(answer.bag_path)["candidates"]}
                    assert {s.candidate_id: float(s.f).hex() for s in answer.candidates} == {
                        c: float(f).hex() for c, f in rescored.items()}

        round_of_ten(tmp_path / "bags")
        first = rss_mb(planner_pid)
        round_of_ten(None)
        second = rss_mb(planner_pid)
        print(f"planner RSS after round 1: {first:.1f} MB, after round 2: {second:.1f} MB")
        assert second - first < 40, (first, second)
    finally:
        for caller in callers:
            caller.close()
        stop_graph(graph, client)


# ---------------------------------------------------------------------------------------------- recording
def read_bag_independently(bag: Path) -> dict[str, list[Any]]:
    """Every message of a bag through rosbags (deserialized), checked against the mcap library's summary and
    the bag's metadata.yaml counts."""
    import yaml

    by_topic: dict[str, list[Any]] = {}
    with AnyReader([bag]) as reader:
        for connection, _, raw in reader.messages():
            by_topic.setdefault(connection.topic, []).append(reader.deserialize(raw, connection.msgtype))
    (mcap_file,) = bag.glob("*.mcap")
    with mcap_file.open("rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None, "no MCAP summary: the file was not closed"
    per_topic = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
    metadata = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    for entry in metadata["topics_with_message_count"]:
        name = entry["topic_metadata"]["name"]
        assert per_topic.get(name, 0) == entry["message_count"] == len(by_topic.get(name, [])), name
    assert metadata["message_count"] == sum(len(v) for v in by_topic.values())
    return by_topic


# The scene inputs as a plan's bag names them (under /incision_planner/input: playing a bag hands no planner a scene).
SCENE_IN_BAG = tuple(topics.bag_topic(t) for t in (topics.SCENE_FORBIDDEN, topics.SCENE_TUMOUR, topics.SCENE_PATH))


def plan_until_some_results(graph: LocalGraph, client: Client, bag_dir: Path, done: int) -> tuple[Any, int, Path]:
    """Start a recorded 60-candidate plan on one worker, return once ``done`` candidates are answered (and the
    recorder has had a moment to catch up): (the call's future, candidates done then, the bag)."""
    Feeder(graph, client).scene()
    future = client.call_async(request(ids=range(60), record=True, bag_dir=str(bag_dir)))
    wait_for(lambda: any(p.done >= done for p in client.progress), 300, f"{done} candidates done", client)
    seen = max(p.done for p in client.progress)
    (bag,) = [p for p in bag_dir.iterdir() if p.is_dir()]
    return future, seen, bag


def test_sigint_of_the_planner_mid_plan_leaves_a_complete_bag(tmp_path: Path) -> None:
    graph, client = start_graph(tmp_path)
    try:
        future, seen, bag = plan_until_some_results(graph, client, tmp_path / "bags", 4)
        client.spin_until(lambda: False, 1.0)  # the recorder catches up with what the planner has seen
        planner = graph.process("planner")
        planner.popen.send_signal(signal.SIGINT)
        assert planner.popen.wait(timeout=60) == 0, log_text(graph)[-2000:]
        assert not future.done()  # stopped mid-plan
        # the call dropped with the node says nothing on its way out (its plan's end published nothing)
        assert "Traceback" not in planner.log_path.read_text(), planner.log_path.read_text()[-3000:]
        topics_ = read_bag_independently(bag)  # rosbags and mcap open it; counts agree with metadata.yaml
        for topic in (*SCENE_IN_BAG, topics.bag_topic(topics.ROBOT_DESCRIPTION), topics.bag_topic(topics.PLAN_SCENE)):
            assert len(topics_[topic]) == 1, topic
        results = {m.candidate_id for m in topics_[topics.bag_topic(topics.RESULTS)]}
        assert len(results) >= seen and results <= set(range(60))
        assert len(results) < 60
        assert len(topics_[topics.bag_topic(topics.JOBS)]) >= len(results)
        frames = {m.header.frame_id for m in topics_[topics.bag_topic(topics.ROLLOUT_JOINT_STATES)]}
        plan_id = topics_[topics.bag_topic(topics.PLAN_SCENE)][0].plan_id
        assert {f"{plan_id}/candidate_{k}" for k in results} <= frames
        np.testing.assert_array_equal(
            np.array([[p.position.x, p.position.y, p.position.z] for p in topics_[SCENE_IN_BAG[2]][0].poses]),
            SCENE.path_poses[:, :3])
    finally:
        stop_graph(graph, client)


def test_sigkill_of_the_planner_mid_plan_leaves_a_recoverable_bag(tmp_path: Path) -> None:
    graph, client = start_graph(tmp_path)
    try:
        future, seen, bag = plan_until_some_results(graph, client, tmp_path / "bags", 4)
        client.spin_until(lambda: False, 2.5)  # chunks complete every second: these results are on disk
        planner = graph.process("planner")
        planner.popen.send_signal(signal.SIGKILL)
        planner.popen.wait(timeout=30)
        assert not future.done()
        with pytest.raises(Exception):  # noqa: B017 - the killed file has no summary: readers refuse it
            read_bag_independently(bag)
        out = tmp_path / "recovered"
        recovered = subprocess.run([sys.executable, "-m", "incision_planner.bag.recover", str(bag), "-o", str(out)],
                                   capture_output=True, text=True, timeout=120)
        assert recovered.returncode == 0, recovered.stderr
        assert "torn bytes dropped" in recovered.stdout or "was complete" in recovered.stdout
        topics_ = read_bag_independently(out)
        for topic in (*SCENE_IN_BAG, topics.bag_topic(topics.PLAN_SCENE)):
            assert len(topics_[topic]) == 1, topic
        results = {m.candidate_id for m in topics_[topics.bag_topic(topics.RESULTS)]}
        assert len(results) >= seen, (sorted(results), seen)
    finally:
        stop_graph(graph, client)


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 4 MB tmpfs: a real file system that fills up (ENOSPC). Needs root (CAP_SYS_ADMIN)."""
    mount = tmp_path / "small_disk"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mount)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode(errors='replace').strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)


def fill(disk: Path, name: str = "filler") -> None:
    """Write until the file system is full."""
    with open(disk / name, "ab", buffering=0) as f:
        try:
            while True:
                f.write(b"\0" * 65536)
        except OSError:
            pass
        try:
            while True:
                f.write(b"\0" * 512)
        except OSError:
            pass


def test_a_full_disk_is_reported_and_the_plan_still_answers(bad: BadSceneGraph, small_disk: Path) -> None:
    bad.feeder.scene()
    # (1) full before the plan: not recorded
    fill(small_disk)
    answer = bad.call(request(record=True, bag_dir=str(small_disk / "bags")))
    assert_same_answer(answer, bad.baseline)
    assert "not recorded" in answer.message and "No space left on device" in answer.message, answer.message
    assert answer.bag_path == ""
    (small_disk / "filler").unlink()
    for leftover in (small_disk / "bags").glob("*"):
        subprocess.run(["rm", "-rf", str(leftover)], check=True)
    # (2) the disk fills while the plan is recorded: the recording stops, reported; the plan goes on
    client = bad.client
    client.progress.clear()
    future = client.call_async(request(ids=range(12), record=True, bag_dir=str(small_disk / "bags")))
    wait_for(lambda: any(p.done >= 1 for p in client.progress), 300, "the plan under way", client)
    fill(small_disk)
    assert client.spin_until(future.done, 300)
    answer = future.result()
    assert answer.success, answer.message
    assert len(answer.candidates) == 12
    assert "recording stopped" in answer.message and "No space left on device" in answer.message, answer.message
    assert "No space left on device" in log_text(bad.graph)
    bad.graph.check_alive()
    (small_disk / "filler").unlink()
    # the part that reached the disk is recoverable
    from incision_planner.bag.reader import recover

    report = recover(answer.bag_path, small_disk.parent / "recovered_full")
    assert report.message_count > 0
    assert len(read_bag_independently(report.output)[topics.bag_topic(topics.SCENE_FORBIDDEN)]) == 1
