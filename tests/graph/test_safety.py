"""Safety of the live graph (issues 13 and 14): tiny and degenerate tumour clouds, a scene published before the
planner starts, an impostor worker, a recorded plan played back into a running graph, and an unchanged cloud
sent once for many plans.

One graph (planner, 1 reference-engine worker, scorer) over DDS on a private domain, short plans (200 steps,
4 candidates of the built-in grid), as in test_robustness.
"""

from __future__ import annotations

import math
import os
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from graph_helpers import BackgroundNode, Client, graph_env, private_domain
from incision_msgs_py.msg import PlanScene, RolloutJob, RolloutResult
from incision_msgs_py.srv import PlanIncision
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from test_robustness import PLANNER, SCENE, SIMULATOR, STEPS, Feeder, assert_same_answer, log_count, request

from incision_planner.apps.local_graph import LocalGraph, executable
from incision_planner.core.model import Outcome
from incision_planner.ros import topics
from incision_planner.ros.convert import array_to_cloud, cloud_to_array
from incision_planner.ros.messages import set_sets

#: a worker's log line for each rollout it ran
ROLLOUT_LINE = r"plan \S+ candidate \d+ \[.*\]: "


@dataclass
class SafetyGraph:
    graph: LocalGraph
    client: Client
    feeder: Feeder
    domain: int
    baseline: PlanIncision.Response  # the first call: the built-in scene, published before the planner started


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SafetyGraph]:
    tmp = tmp_path_factory.mktemp("safety")
    domain = private_domain()
    client = Client(domain, f"safety_client_{domain}")
    graph = None
    try:
        client.publish_scene(SCENE)  # latched, before any node of the graph exists
        graph = LocalGraph(workers=1, log_dir=tmp / "logs", planner_params=[*PLANNER, f"bag_dir:={tmp / 'bags'}"],
                           simulator_params=SIMULATOR, env=graph_env(domain)).start()
        client.wait_for_service()
        baseline = client.call(request(record=True), timeout_s=300)
        yield SafetyGraph(graph, client, Feeder(graph, client), domain, baseline)
    finally:
        client.close()
        if graph is not None:
            graph.stop()


@pytest.mark.graph
def test_a_planner_started_after_the_scene_was_published_still_plans(live: SafetyGraph) -> None:
    """Issue 13 scene race: the scene topics are latched, so a planner that starts after they were published
    (the scene bag replayed with ``replay --hold``, a planning station that published first) gets them."""
    assert live.baseline.success, live.baseline.message
    assert len(live.baseline.candidates) == 4 and live.baseline.bag_path


@pytest.mark.graph
def test_defect1_tiny_tumour_cloud_answered(live: SafetyGraph) -> None:
    """Issue 13 defect 1: a tumour cloud of 1-3 points is answered with an error naming the tumour, and the
    planner goes on serving."""
    for count in (1, 3):
        live.feeder.publish(topics.SCENE_TUMOUR, array_to_cloud(SCENE.tumour_cloud[:count], SCENE.frame_id))
        response = live.client.call(request(), timeout_s=120)
        live.graph.check_alive()
        assert not response.success
        assert response.message == f"tumour: need at least 4 points (T, 3) to fit a sphere, got ({count}, 3)"
    # 4 identical points (defect 6): a 1 mm sphere about them, said so in the answer
    live.feeder.publish(topics.SCENE_TUMOUR, array_to_cloud(np.tile(SCENE.tumour_center, (4, 1)), SCENE.frame_id,
                                                            dtype=np.float64))
    response = live.client.call(request(), timeout_s=300)
    assert response.success, response.message
    assert "4 points are coincident" in response.message and "raised to the minimum 0.001 m" in response.message
    live.feeder.publish(topics.SCENE_TUMOUR, array_to_cloud(SCENE.tumour_cloud, SCENE.frame_id, dtype=np.float64))
    assert_same_answer(live.client.call(request(record=True), timeout_s=300), live.baseline)


class Impostor(BackgroundNode):
    """A node on the graph's domain that answers every job handed to another worker at once, with a well-formed
    result under its own name (feasible, zero forces: a better F than any real rollout)."""

    def __init__(self, domain: int) -> None:
        super().__init__(domain, "impostor")
        self.sent: list[RolloutResult] = []
        self.results = self.node.create_publisher(RolloutResult, topics.RESULTS, topics.RESULTS_QOS)
        self.jobs = self.node.create_subscription(RolloutJob, topics.JOBS, self._on_job, topics.STREAM)
        self.start()

    def _on_job(self, job: RolloutJob) -> None:
        msg = RolloutResult(plan_id=job.plan_id, job_id=job.job_id, worker=self.node.get_fully_qualified_name(),
                            candidate_id=job.candidate_id, session_id=job.session_id)
        msg.index, msg.point = list(job.index), job.point
        msg.reason, msg.steps_done = int(Outcome.FEASIBLE), STEPS
        set_sets(msg, {"k_c": [0.0] * STEPS, "k_tau": [0.0] * STEPS, "k_a": [0.0] * STEPS, "k_delta": [1.0] * STEPS,
                       "k_kappa": [1.5] * STEPS})
        msg.max_rcm_error_m = msg.max_tip_error_m = 0.0
        msg.min_forbidden_distance_m = 1.0
        self.results.publish(msg)
        self.sent.append(msg)


@pytest.mark.graph
def test_results_for_jobs_a_worker_was_not_given_are_ignored(live: SafetyGraph) -> None:
    """Issue 14: the impostor's results (for jobs handed to the real worker) reach the planner and the scorer
    first; both ignore them, and the answer equals the clean run. The impostor's results are feasible with zero
    forces, better than any real rollout: had the scorer ranked one, the optimum would differ. (How many the
    scorer logs as not given depends on the order it hears the job and the result in, which it does not
    control: a result heard before the plan is held, and one for a candidate already scored is dropped.)"""
    impostor = Impostor(live.domain)
    try:
        assert live.client.spin_until(lambda: impostor.jobs.get_publisher_count() >= 1
                                      and impostor.results.get_subscription_count() >= 2, 30.0)
        response = live.client.call(request(), timeout_s=300)
        assert len(impostor.sent) >= len(request().candidates)
    finally:
        impostor.close()
    assert_same_answer(response, live.baseline)
    assert log_count(live.graph, r"result of '/impostor' for job \d+, which it was not given: ignored") >= 4


def bag_messages(bag: Path, topic: str) -> list[bytes]:
    """The serialized (CDR) messages of ``topic`` in a plan's bag (a directory of MCAP files)."""
    from mcap.reader import make_reader

    found = []
    for path in sorted(bag.glob("*.mcap")):
        with path.open("rb") as f:
            found += [bytes(message.data) for _, _, message in make_reader(f).iter_messages(topics=[topic])]
    return found


@pytest.mark.graph
def test_playing_a_plan_bag_into_a_live_graph_changes_nothing(live: SafetyGraph) -> None:
    """Issue 13: every topic of a recorded plan played back into the running graph (its plan scene and jobs
    addressed to the live worker's name, its results and scores, its recorded scene inputs): no worker runs a
    rollout, the planner receives no scene, the live answer is the same."""
    bag = Path(live.baseline.bag_path)
    # a bag is read after its closed status (it closes after the answer)
    closed = live.client.wait_for_recording(live.baseline.plan_id)
    assert closed.bag_complete, closed.message
    rollouts = log_count(live.graph, ROLLOUT_LINE, "simulator_1")
    scenes_received = log_count(live.graph, r"received /scene/", "planner")
    assert scenes_received >= 3  # the live scene: forbidden, tumour, path
    assert rollouts >= 1  # the worker's progress lines (rate-limited: not one per rollout)
    # Every result on the wire during the play must be one of the bag's, byte for byte: a rollout run (or a
    # job given back) because of the play would be a result of its own (stamped now). Volatile: no history, and
    # it matches the live publishers (the worker's, the planner's) and the play's (volatile) alike.
    heard: list[bytes] = []
    volatile = QoSProfile(depth=256, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    results = live.client.node.create_subscription(RolloutResult, topics.RESULTS, heard.append, volatile, raw=True)
    assert live.client.spin_until(lambda: results.get_publisher_count() >= 2, 30.0)  # the worker and the planner
    env = {**os.environ, **graph_env(live.domain)}
    played = subprocess.run([str(executable("replay")), str(bag), "--rate", "4", "--wait-subscribers", "1",
                             "--wait-timeout", "3", "--hold", "2"], env=env, capture_output=True, text=True,
                            timeout=120, stdin=subprocess.DEVNULL)
    assert played.returncode == 0, played.stderr
    live.client.spin_until(lambda: False, 2.0)  # anything the play started would be under way by now
    live.graph.check_alive()
    recorded = set(bag_messages(bag, topics.bag_topic(topics.RESULTS)))
    extra = [deserialize_message(data, RolloutResult) for data in set(heard) - recorded]
    assert recorded and not extra, "results not the bag's: " + ", ".join(
        f"{r.plan_id} job {r.job_id} from {r.worker}" for r in extra)
    assert log_count(live.graph, ROLLOUT_LINE, "simulator_1") == rollouts
    assert log_count(live.graph, r"received /scene/", "planner") == scenes_received
    assert_same_answer(live.client.call(request(), timeout_s=300), live.baseline)
    assert math.isfinite(live.baseline.f)



def test_the_readme_viewing_recipe_plays_the_view_topics() -> None:
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    (line,) = [ln for ln in readme.splitlines() if ln.startswith("ros2 bag play <bag> --topics ")]
    assert line.split("--topics ")[1].split() == list(topics.VIEW_TOPICS)


@pytest.mark.graph
def test_defect8_an_unchanged_cloud_is_sent_once_and_a_late_worker_still_plans(live: SafetyGraph) -> None:
    """Issue 13 defect 8 on the wire: plan scenes of an unchanged forbidden cloud carry no cloud and name the plan
    scene that does, which is in the topic's history; a worker that joins afterwards gets the carrier from the
    history and runs jobs of a plan that names it; a recorded plan's bag holds the whole cloud."""
    from rosbags.highlevel import AnyReader

    history: list[PlanScene] = []
    live.client.node.create_subscription(PlanScene, topics.PLAN_SCENE, history.append, topics.PLAN_SCENE_QOS)
    first = live.client.call(request(), timeout_s=300)
    second = live.client.call(request(record=True), timeout_s=300)
    assert live.client.spin_until(lambda: second.plan_id in {s.plan_id for s in history}, 30)
    cloud = np.asarray(SCENE.forbidden, dtype=np.float64)
    session = next(s.session_id for s in history if s.plan_id == first.plan_id)
    ours = [s for s in history if s.session_id == session]
    named = 0
    for k, scene in enumerate(ours):
        if scene.forbidden_from:  # no cloud; its carrier came before it, at most depth - 1 plan scenes back
            named += 1
            assert len(scene.forbidden.data) == 0
            back = [j for j in range(k) if ours[j].plan_id == scene.forbidden_from]
            assert back and k - back[0] <= topics.PLAN_SCENE_QOS.depth - 1
            assert not ours[back[0]].forbidden_from
        else:
            np.testing.assert_array_equal(cloud_to_array(scene.forbidden, "forbidden").points, cloud)
    assert named >= 2  # first and second (the scene did not change since the baseline)
    assert {first.plan_id, second.plan_id} <= {s.plan_id for s in ours if s.forbidden_from}

    late = live.graph.start_worker("simulator_late")
    live.client.wait_for_workers({"/simulator_1", "/simulator_late"})
    third = live.client.call(request(), timeout_s=300)
    assert_same_answer(third, live.baseline)
    assert log_count(live.graph, rf"plan {third.plan_id} candidate \d+ \[.*\]: ", late.name) >= 1
    assert "unusable plan scene" not in late.log_path.read_text()

    with AnyReader([Path(second.bag_path)]) as reader:
        (connection,) = [c for c in reader.connections if c.topic == topics.bag_topic(topics.PLAN_SCENE)]
        (recorded,) = [reader.deserialize(raw, connection.msgtype) for _, _, raw in reader.messages([connection])]
    assert recorded.forbidden_from == "" and recorded.plan_id == second.plan_id
    points = np.frombuffer(bytes(recorded.forbidden.data), dtype="<f8").reshape(-1, 3)
    np.testing.assert_array_equal(points, cloud)
