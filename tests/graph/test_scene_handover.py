"""The README's flow, with the scene handed over and confirmed: the scene bag replayed for about a second (``make
scene``: the replay holds its publishers until the planner's scene status shows the scene, then leaves), a call
made right after it plans that scene; recorded, the plan's bag holds the scene inputs bit-equal to the scene bag's
messages, although their publisher is gone; ``replay BAG --scene`` into a fresh planner plans the same optimum,
with the same F for every candidate."""

from __future__ import annotations

import math
import os
import subprocess
from pathlib import Path

import pytest
from graph_helpers import RECORDING_ROOT, Client, graph_env, private_domain
from incision_msgs_py.msg import SceneStatus
from incision_msgs_py.srv import PlanIncision

from incision_planner.apps.local_graph import LocalGraph, executable
from incision_planner.bag.reader import bag_info, read_bag
from incision_planner.ros import topics

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parents[2]
SCENE_BAG = ROOT / "bags" / "nephrectomy_scene"
PLANNER = ["steps:=300", RECORDING_ROOT]

try:
    import incision_planner.core.fast  # noqa: F401

    ENGINE = "fast"
except ImportError:
    ENGINE = "reference"


def replay(bag: Path | str, domain: int, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(executable("replay")), str(bag), *args], env={**os.environ, **graph_env(domain)},
                          capture_output=True, text=True, timeout=300)


def graph(tmp_path: Path, name: str) -> tuple[LocalGraph, Client, int]:
    domain = private_domain()
    local = LocalGraph(workers=1, log_dir=tmp_path / f"{name}_logs", planner_params=PLANNER,
                       simulator_params=[f"engine:={ENGINE}"], env=graph_env(domain))
    local.start()
    client = Client(domain, f"{name}_client")
    return local, client, domain


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[PlanIncision.Response, SceneStatus]:
    """A recorded plan of the scene bag's scene, called right after a 1 s replay of it; and the planner's scene
    status then."""
    tmp_path = tmp_path_factory.mktemp("handover")
    local, client, domain = graph(tmp_path, "first")
    statuses: list[SceneStatus] = []
    client.node.create_subscription(SceneStatus, topics.SCENE_STATUS, statuses.append, topics.LATCHED)
    try:
        client.wait_for_workers({"/simulator_1"})
        played = replay(SCENE_BAG, domain, "--hold", "1", "--wait-scene", "120")
        assert played.returncode == 0, played.stderr
        # the replay has left: the call finds the scene the planner confirmed, nothing is published any more
        response = client.call(PlanIncision.Request(record=True, bag_dir=str(tmp_path / "bags")), timeout_s=600)
        assert response.success, response.message
        closed = client.wait_for_recording(response.plan_id)
        assert closed.bag_complete, closed.message
        client.spin_until(lambda: bool(statuses) and statuses[-1].ready, 10.0)
        local.check_alive()
    finally:
        client.close()
        local.stop()
    return response, statuses[-1]


def test_the_scene_status_describes_the_scene_held(recorded) -> None:
    _, status = recorded
    published = {m.topic: m for m in read_bag(SCENE_BAG)}
    assert status.ready and not status.missing
    assert sorted(status.topics) == sorted(published)  # the root namespace: the scene bag's own names
    from incision_planner.bag.reader import deserialize

    for k, topic in enumerate(status.topics):
        msg = deserialize(published[topic].type_name, published[topic].data)
        size = msg.width * msg.height if hasattr(msg, "width") else len(msg.poses)
        assert status.sizes[k] == size and status.bytes[k] == len(published[topic].data)
        assert (status.stamps[k].sec, status.stamps[k].nanosec) == (msg.header.stamp.sec, msg.header.stamp.nanosec)
        assert status.frame_ids[k] == msg.header.frame_id == status.header.frame_id
        assert status.types[k] == published[topic].type_name


def test_the_plan_bag_holds_the_scene_as_published(recorded) -> None:
    response, _ = recorded
    published = {topics.scene_input_of(m.topic): m.data for m in read_bag(SCENE_BAG)}
    declared = {t.name: t for t in bag_info(response.bag_path).topics}
    scene_topics = [topics.bag_topic(row.name) for row in topics.SCENE_INPUTS]
    assert all(name in declared for name in scene_topics)  # all four, the candidates' too (none was published)
    recorded_msgs: dict[str | None, list[bytes]] = {}
    plan_scene_ns = min(m.log_time_ns for m in read_bag(response.bag_path, [topics.bag_topic(topics.PLAN_SCENE)]))
    for m in read_bag(response.bag_path, scene_topics):
        recorded_msgs.setdefault(topics.scene_input_of(m.topic), []).append(m.data)
        assert m.log_time_ns <= plan_scene_ns  # received before the plan started
        assert declared[m.topic].qos[0].durability == "transient_local"  # latched, as it travelled
    assert recorded_msgs == {topic: [data] for topic, data in published.items()}


def test_replaying_the_plan_bags_scene_into_a_fresh_planner_plans_the_same(recorded, tmp_path: Path) -> None:
    response, _ = recorded
    local, client, domain = graph(tmp_path, "again")
    try:
        client.wait_for_workers({"/simulator_1"})
        played = replay(response.bag_path, domain, "--scene", "--wait-scene", "120")
        assert played.returncode == 0, played.stderr
        again = client.call(PlanIncision.Request(), timeout_s=600)
    finally:
        client.close()
        local.stop()
    assert again.success, again.message
    assert again.optimal_candidate_id == response.optimal_candidate_id and again.f == response.f
    for a, b in zip(again.candidates, response.candidates, strict=True):
        assert a.candidate_id == b.candidate_id and a.reason == b.reason
        assert a.f == b.f or (math.isnan(a.f) and math.isnan(b.f))


def test_waiting_for_a_planner_that_is_not_there_names_what_is_missing(tmp_path: Path) -> None:
    played = replay(SCENE_BAG, private_domain(), "--wait-scene", "2")
    assert played.returncode == 1
    lines = [line for line in played.stderr.splitlines() if line.startswith("replay:")]
    assert len(lines) == 1 and "did not report the scene within 2 s" in lines[0], played.stderr
    assert f"/{topics.SCENE_STATUS}" in lines[0] and "Traceback" not in played.stderr
