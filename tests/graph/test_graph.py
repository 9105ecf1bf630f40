"""The ROS graph end to end: real nodes in separate processes over DDS (localhost, private domains).

A plan of the built-in scene (the whole 10 s path at dt = 0.01 s, 1000 steps, to keep the suite short):
the service answer equals the offline plan of the same scene; the bag holds what was published (read with
rosbags and with mcap); replaying the bag into a fresh planner reproduces the answer; a planner without
workers answers with an error in bounded time; killing one of two workers mid-plan still yields every
candidate.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from graph_helpers import RECORDING_ROOT, Client, graph_env, private_domain
from mcap.reader import make_reader
from plan_schema import validate_plan
from rosbags.highlevel import AnyReader

from incision_planner.apps.local_graph import LocalGraph, executable
from incision_planner.core.engines import reference_rollout
from incision_planner.core.metrics import StepSets, cost_terms
from incision_planner.core.model import Outcome
from incision_planner.core.scene import builtin_scene
from incision_planner.core.search import plan_scene
from incision_planner.ros import topics
from incision_planner.ros.messages import sets_of

pytestmark = pytest.mark.graph  # every test here starts the local graph or nodes

try:
    from incision_planner.core.fast import fast_rollout

    ENGINE, ROLLOUT = "fast", fast_rollout
except ImportError:  # the graph test does not depend on which engine the workers run
    ENGINE, ROLLOUT = "reference", reference_rollout

STEPS, DT = 1000, 0.01
PLANNER = [f"steps:={STEPS}", f"dt:={DT}", RECORDING_ROOT]


def scene_for_test():
    scene = builtin_scene()
    return replace(scene, settings=replace(scene.settings, steps=STEPS, dt=DT))


@pytest.fixture(scope="module")
def offline():
    """The offline plan of the same scene (same engine as the workers), the oracle of the graph."""
    return plan_scene(scene_for_test(), rollout=ROLLOUT, processes=2)


@pytest.fixture(scope="module")
def first_graph(tmp_path_factory):
    domain = private_domain()
    logs = tmp_path_factory.mktemp("graph1_logs")
    graph = LocalGraph(workers=2, log_dir=logs, planner_params=PLANNER, simulator_params=[f"engine:={ENGINE}"],
                       env=graph_env(domain))
    graph.start()
    client = Client(domain)
    try:
        yield graph, client
    finally:
        client.close()
        codes = graph.stop()
        assert all(code == 0 for code in codes.values()), f"unclean stop {codes}; logs in {logs}"


@pytest.fixture(scope="module")
def first_answer(first_graph, tmp_path_factory):
    graph, client = first_graph
    published = client.publish_scene(scene_for_test())
    client.wait_for_planner_scene()
    client.wait_for_workers({"/simulator_1", "/simulator_2"})
    bag_dir = tmp_path_factory.mktemp("bags")
    from incision_msgs_py.srv import PlanIncision

    response = client.call(PlanIncision.Request(record=True, bag_dir=str(bag_dir)), timeout_s=900)
    assert not response.bag_complete  # answered before the recorder has drained the plan's traffic
    closed = client.wait_for_recording(response.plan_id)  # the bag is read after its closed status
    assert closed.bag_complete and closed.bag_path == response.bag_path, closed.message
    assert closed.report_path == response.bag_path + "_report"
    graph.check_alive()
    return response, published


def assert_same_scores(response, plan, rel: float = 1e-9) -> None:
    assert len(response.candidates) == len(plan.candidates)
    for score, record in zip(response.candidates, plan.candidates, strict=True):
        assert score.candidate_id == record.candidate_id
        assert Outcome(score.reason) is record.outcome, (score.reason_text, record.reason_text)
        np.testing.assert_allclose([score.point.x, score.point.y, score.point.z], record.point, rtol=0, atol=1e-15)
        if record.cost is None:
            assert not score.feasible and math.isnan(score.f)
            continue
        for got, want in ((score.f, record.cost.f), (score.f_f, record.cost.f_f),
                          (score.f_delta, record.cost.f_delta), (score.f_kappa, record.cost.f_kappa)):
            assert got == pytest.approx(want, rel=rel, abs=1e-300)


def test_service_answer_equals_the_offline_plan(first_answer, offline) -> None:
    response, _ = first_answer
    assert response.success, response.message
    assert response.optimal_candidate_id == offline.optimal_id
    best = offline.optimal
    assert list(response.optimal_index) == list(best.index)
    assert response.optimal.header.frame_id == "base_link"
    assert response.f == pytest.approx(best.cost.f, rel=1e-9)
    assert_same_scores(response, offline)
    assert any(not s.feasible for s in response.candidates), "the scene excludes some candidates"
    settings = json.loads(response.settings_json)
    assert settings["simulation"]["steps"] == STEPS
    assert response.settings.steps == STEPS and response.settings.dt == settings["dt"]  # the typed copy


def _cloud_points(msg) -> np.ndarray:
    """x, y, z of a rosbags-deserialised PointCloud2 (float64, packed as the test published it)."""
    offsets = {f.name: f.offset for f in msg.fields}
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(-1, msg.point_step)
    return np.stack([data[:, offsets[a]: offsets[a] + 8].copy().view("<f8")[:, 0] for a in "xyz"], axis=1)


def test_the_bag_holds_what_was_published(first_answer) -> None:
    response, _ = first_answer
    bag = Path(response.bag_path)
    assert (bag / "metadata.yaml").is_file()
    scene = scene_for_test()
    counts: dict[str, int] = {}
    by_id_for_trace = {s.candidate_id: s for s in response.candidates}
    urdf = ""
    joint_frames: dict[str, int] = {}
    last_markers = None
    results_by_job = {}
    trajectories: dict[str, list[tuple[int, list[float]]]] = {}  # frame (or "optimum") -> (stamp, positions)
    with AnyReader([bag]) as reader:
        for connection, _, raw in reader.messages():
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
            msg = reader.deserialize(raw, connection.msgtype)
            if connection.topic == topics.bag_topic(topics.SCENE_FORBIDDEN):
                np.testing.assert_array_equal(_cloud_points(msg), scene.forbidden)
            elif connection.topic == topics.bag_topic(topics.SCENE_PATH):
                poses = np.array([[p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y,
                                   p.orientation.z, p.orientation.w] for p in msg.poses])
                np.testing.assert_array_equal(poses, scene.path_poses)
            elif connection.topic == topics.bag_topic(topics.RESULTS):
                results_by_job[msg.job_id] = msg
            elif connection.topic == topics.bag_topic(topics.ROLLOUT_JOINT_STATES):
                joint_frames[msg.header.frame_id] = joint_frames.get(msg.header.frame_id, 0) + 1
                assert list(msg.name)[-2:] == ["tool_joint_1", "tool_joint_2"] and len(msg.position) == 9
                trajectories.setdefault(msg.header.frame_id, []).append((stamp_ns(msg), list(msg.position)))
            elif connection.topic == topics.bag_topic(topics.OPTIMAL_JOINT_STATES):
                trajectories.setdefault("optimum", []).append((stamp_ns(msg), list(msg.position)))
            elif connection.topic == topics.bag_topic(topics.MARKERS):
                last_markers = msg  # the scorer's interim ones are throttled; the complete plan's comes last
            elif connection.topic == topics.bag_topic(topics.PLAN_RESULT):
                assert msg.plan_id == response.plan_id and msg.f == response.f
            elif connection.topic == topics.bag_topic(topics.ROBOT_DESCRIPTION):
                urdf = msg.data
            elif connection.topic == topics.bag_topic(topics.SCENE_MARKERS):
                by_ns = {m.ns: m for m in msg.markers}
                assert len(by_ns["scene/forbidden"].points) == len(scene.forbidden)
                assert len(by_ns["scene/path"].points) == len(scene.path_poses)
                assert by_ns["scene/tumour"].scale.x == pytest.approx(0.02, rel=1e-6)
            elif connection.topic == topics.bag_topic(topics.TRACE_MARKERS):
                dot = next(m for m in msg.markers if m.ns == "trace/incision")
                best = by_id_for_trace[response.optimal_candidate_id]
                assert (dot.pose.position.x, dot.pose.position.y, dot.pose.position.z) == (
                    best.point.x, best.point.y, best.point.z)
    # the scene inputs as received, under their recorded names only (a plain play hands no live planner a scene)
    assert [counts[topics.bag_topic(t)] for t in (topics.SCENE_FORBIDDEN, topics.SCENE_PATH, topics.SCENE_TUMOUR)] \
        == [1, 1, 1]
    assert not set(counts) & {topics.qualified(t.name) for t in topics.SCENE_INPUTS}
    assert counts[topics.bag_topic(topics.JOBS)] >= 60
    assert counts[topics.bag_topic(topics.PLAN_RESULT)] == 1 and counts[topics.bag_topic(topics.PLAN_SCENE)] == 1
    # what RViz / Foxglove need to replay the optimum: the robot + tool URDF and its joint trajectory
    import pinocchio as pin

    model = pin.buildModelFromXML(urdf)
    assert [model.names[j] for j in range(1, model.njoints)][-2:] == ["tool_joint_1", "tool_joint_2"]
    assert counts[topics.bag_topic(topics.OPTIMAL_JOINT_STATES)] == STEPS // 10
    assert counts[topics.bag_topic(topics.TRACE_MARKERS)] == 1 and counts[topics.bag_topic(topics.SCENE_MARKERS)] == 1
    # and the plan's report next to its bag
    report = Path(response.bag_path + "_report")
    text = (report / "report.md").read_text()
    assert f"grid index (i, j) = ({response.optimal_index[0]}, {response.optimal_index[1]})" in text
    assert (report / "heatmap_F.png").stat().st_size > 0 and (report / "scene_3d.png").stat().st_size > 0
    # job ids 0-59: the candidates (job k is candidate k); 60: the optimum's, published by the worker that ran
    # it from the rollout it kept: the same trajectory, and the same result (its wall time too: not a re-run)
    assert sorted(results_by_job) == list(range(61))
    results = {k: results_by_job[k] for k in range(60)}
    optimum, best = results_by_job[60], results_by_job[response.optimal_candidate_id]
    assert (optimum.candidate_id, optimum.worker) == (response.optimal_candidate_id, best.worker)
    assert optimum.elapsed_s == best.elapsed_s and list(optimum.set_values) == list(best.set_values)
    # the optimum's rows again (positions and simulated times), in the slot after the last candidate's
    best_rows = trajectories[f"{response.plan_id}/candidate_{response.optimal_candidate_id}"]
    assert [q for _, q in trajectories["optimum"]] == [q for _, q in best_rows]
    assert [t - trajectories["optimum"][0][0] for t, _ in trajectories["optimum"]] == [
        t - best_rows[0][0] for t, _ in best_rows]
    slot = STEPS * round(DT * 1e9)
    assert trajectories["optimum"][0][0] - best_rows[0][0] == (60 - response.optimal_candidate_id) * slot
    # the scorer's last markers: a sphere at every candidate, the optimum cyan, the excluded ones red
    spheres = {m.id: m for m in last_markers.markers if m.ns == f"candidates/{response.plan_id}"}
    assert sorted(spheres) == list(range(60))
    for k, sphere in spheres.items():
        score = by_id_for_trace[k]
        assert (sphere.pose.position.x, sphere.pose.position.y, sphere.pose.position.z) == (
            score.point.x, score.point.y, score.point.z)
        colour = (sphere.color.r, sphere.color.g, sphere.color.b)
        if k == response.optimal_candidate_id:
            assert colour == (0.0, 1.0, 1.0)
        elif not score.feasible:
            assert colour == (1.0, 0.0, 0.0)
    by_id = {s.candidate_id: s for s in response.candidates}
    for candidate_id, msg in results.items():
        # The recorded metric sets re-score to the service's answer (eq 22-26), and every rollout's
        # trajectory is there: one JointState every 10th step up to the step where it stopped.
        if msg.reason == Outcome.FEASIBLE:
            sets = StepSets(**sets_of(msg))
            assert cost_terms(sets, scene.weights).f == by_id[candidate_id].f
        assert joint_frames.get(f"{response.plan_id}/candidate_{candidate_id}", 0) == recorded_joint_states(msg)
    # The same file through the mcap library: profile, encodings, and the counts of metadata.yaml.
    import yaml

    metadata = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert metadata["version"] == 9 and metadata["storage_identifier"] == "mcap"
    (mcap_file,) = bag.glob("*.mcap")
    with mcap_file.open("rb") as stream:
        reader = make_reader(stream)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "ros2"
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        per_topic = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
    for entry in metadata["topics_with_message_count"]:
        name = entry["topic_metadata"]["name"]
        assert per_topic.get(name, 0) == entry["message_count"] == counts.get(name, 0)


def test_foxglove_s_ros2_decoder_reads_every_message_of_the_bag(first_answer) -> None:
    """Foxglove's own ROS 2 decoder of MCAP (mcap_ros2, from each channel's ros2msg schema text) decodes every
    message of the plan bag, topic by topic as many as rosbags reads, and its /tf transforms are rosbags'."""
    from mcap_ros2.decoder import DecoderFactory

    response, _ = first_answer
    bag = Path(response.bag_path)
    counts: dict[str, int] = {}
    tf: list[tuple[str, str, float, float, float]] = []
    for file in sorted(bag.glob("*.mcap")):
        with file.open("rb") as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            for schema, channel, _, decoded in reader.iter_decoded_messages():
                assert schema is not None and schema.encoding == "ros2msg", channel.topic
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                if channel.topic == topics.TF:
                    tf += [(t.header.frame_id, t.child_frame_id, t.transform.translation.x,
                            t.transform.translation.y, t.transform.translation.z) for t in decoded.transforms]
    want: dict[str, int] = {}
    want_tf: list[tuple[str, str, float, float, float]] = []
    with AnyReader([bag]) as reader:
        for connection, _, raw in reader.messages():
            want[connection.topic] = want.get(connection.topic, 0) + 1
            if connection.topic == topics.TF:
                msg = reader.deserialize(raw, connection.msgtype)
                want_tf += [(t.header.frame_id, t.child_frame_id, t.transform.translation.x,
                             t.transform.translation.y, t.transform.translation.z) for t in msg.transforms]
    assert counts == want
    assert tf and tf == want_tf


def test_the_bag_animates_the_arm_as_the_workers_computed_it(first_graph, first_answer) -> None:
    """Issue 23: each rollout's JointState rows in the bag are what its worker sent the recorder (counts, names,
    values bit-equal), the bag's /tf is pinocchio's forward kinematics of the bag's own URDF at each JointState's
    stamp (to 1e-9 m), and no frame's stamps or log times go backwards."""
    import pinocchio as pin
    from incision_msgs_py.msg import RolloutTrajectory

    response, _ = first_answer
    _, client = first_graph
    sent: dict[str, RolloutTrajectory] = {}  # the workers' latched history: the plan's 61 trajectories
    client.node.create_subscription(RolloutTrajectory, topics.ROLLOUT_TRAJECTORIES,
                                    lambda m: sent.setdefault(m.header.frame_id, m), topics.TRAJECTORIES_QOS)
    assert client.spin_until(lambda: sum(f.startswith(response.plan_id + "/") for f in sent) == 61, 60.0)
    states: dict[str, list] = {}  # frame -> [(stamp, log time, names, positions)]
    tf_at: dict[int, list] = {}  # stamp -> transforms
    tf_log: list[tuple[int, int]] = []  # (stamp, log time) of every /tf message
    statics, urdf = [], ""
    with AnyReader([Path(response.bag_path)]) as reader:
        for connection, log_time, raw in reader.messages():
            if connection.topic in (topics.bag_topic(topics.ROLLOUT_JOINT_STATES),
                                    topics.bag_topic(topics.OPTIMAL_JOINT_STATES)):
                msg = reader.deserialize(raw, connection.msgtype)
                states.setdefault(msg.header.frame_id, []).append(
                    (stamp_ns(msg), log_time, list(msg.name), np.array(msg.position)))
            elif connection.topic in (topics.TF, topics.TF_STATIC):
                msg = reader.deserialize(raw, connection.msgtype)
                assert connection.msgtype == "tf2_msgs/msg/TFMessage"
                if connection.topic == topics.TF_STATIC:
                    statics += list(msg.transforms)
                    continue
                (stamp,) = {stamp_ns(t) for t in msg.transforms}
                tf_at.setdefault(stamp, []).append(list(msg.transforms))
                tf_log.append((stamp, log_time))
            elif connection.topic == topics.bag_topic(topics.ROBOT_DESCRIPTION):
                urdf = reader.deserialize(raw, connection.msgtype).data
    assert set(states) == {f for f, m in sent.items() if len(m.times_s)}
    for frame, trajectory in sent.items():
        if not frame.startswith(response.plan_id + "/"):
            continue
        rows = states.get(frame, [])
        q = np.asarray(trajectory.positions, dtype=float).reshape(len(trajectory.times_s), -1)
        assert len(rows) == len(q), frame
        assert all(names == list(trajectory.joint_names) for _, _, names, _ in rows), frame
        assert np.array_equal(np.array([p for *_, p in rows]).reshape(q.shape), q), frame
        stamps, logs = [r[0] for r in rows], [r[1] for r in rows]
        assert stamps == logs and all(np.diff(stamps) > 0), frame  # stamped and logged alike, never backwards
    assert len(statics) == 1 and statics[0].child_frame_id == "tool_tip"
    assert [s for s, _ in tf_log] == [t for _, t in tf_log] and all(np.diff([s for s, _ in tf_log]) > 0)
    model = pin.buildModelFromXML(urdf)
    data = model.createData()
    checked = 0
    for rows in states.values():
        for stamp, _, _, position in rows:
            (transforms,) = tf_at[stamp]  # one /tf per JointState, at its stamp
            edges = {t.child_frame_id: t for t in transforms + statics}
            pin.forwardKinematics(model, data, position)
            pin.updateFramePlacements(model, data)
            for link in edges:
                placement, at = pin.SE3.Identity(), link
                while at != "base_link":
                    t = edges[at]
                    r, v = t.transform.rotation, t.transform.translation
                    placement = pin.SE3(pin.Quaternion(r.w, r.x, r.y, r.z).matrix(), np.array([v.x, v.y, v.z])) \
                        * placement
                    at = t.header.frame_id
                want = data.oMf[model.getFrameId(link)].translation
                np.testing.assert_allclose(placement.translation, want, rtol=0, atol=1e-9)
            checked += 1
    assert checked == sum(len(rows) for rows in states.values()) == len(tf_log)


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def recorded_joint_states(result) -> int:
    """The JointStates a rollout publishes (every 10th step): up to the end of the path when feasible, up to and
    including the step of the penetration when the forbidden region stopped it, none without a rollout."""
    if result.reason == Outcome.FEASIBLE:
        return STEPS // 10
    if result.reason == Outcome.VIOLATES_FORBIDDEN_REGION:
        return result.steps_done // 10 + 1
    return 0


def test_a_later_recorded_plan_holds_every_state_and_exact_messages(first_graph, first_answer, tmp_path) -> None:
    """A second recorded plan of the same graph: its bag holds every rollout's joint states too (a recorder that
    subscribed to the streams only while a bag was open joined the workers' histories late and got none of
    them), only its own. Every message is its type's CDR: the streams, the plan scene and result cut to their
    exact length; the rest as they travelled, at most padded to a multiple of 4 bytes."""
    from incision_msgs_py.srv import PlanIncision
    from rclpy.serialization import deserialize_message

    from incision_planner.bag.cdr import exact_cdr, serialize_exact
    from incision_planner.ros.messages import point_msg

    first, _ = first_answer
    _, client = first_graph
    feasible = [s for s in first.candidates if s.feasible][:2]
    stopped = [s for s in first.candidates if s.reason == Outcome.VIOLATES_FORBIDDEN_REGION][:1]
    chosen = feasible + stopped
    assert len(chosen) == 3
    request = PlanIncision.Request(candidates=[point_msg([s.point.x, s.point.y, s.point.z]) for s in chosen],
                                   record=True, bag_dir=str(tmp_path))
    response = client.call(request, timeout_s=600)
    assert response.success, response.message
    closed = client.wait_for_recording(response.plan_id)
    assert closed.bag_complete, closed.message
    types = {topics.bag_topic(t.name): t.type for t in topics.RECORDED}  # /tf: a type name (no tf2_msgs here)
    trimmed = {topics.bag_topic(t) for t in (topics.ROLLOUT_JOINT_STATES, topics.OPTIMAL_JOINT_STATES,
                                             topics.PLAN_SCENE, topics.PLAN_RESULT, topics.ROBOT_DESCRIPTION)} | {
        topics.bag_topic(t.name) for t in topics.SCENE_INPUTS}
    frames: dict[str, int] = {}
    results = {}
    with AnyReader([Path(response.bag_path)]) as reader:
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)  # rosbags' size check: at most 3 bytes past the message
            if isinstance(types[connection.topic], str):  # /tf: its exact CDR is tests/test_bag_tf.py's
                continue
            msg = deserialize_message(raw, types[connection.topic])
            # The bytes outside the padding are those of a fresh serialization of the same message.
            exact = serialize_exact(msg)
            assert exact_cdr(msg, raw) == exact, connection.topic
            if connection.topic in trimmed:
                assert raw == exact, connection.topic
            else:
                assert len(exact) <= len(raw) <= (len(exact) + 3) // 4 * 4, connection.topic
            if connection.topic == topics.bag_topic(topics.ROLLOUT_JOINT_STATES):
                frames[msg.header.frame_id] = frames.get(msg.header.frame_id, 0) + 1
            elif connection.topic == topics.bag_topic(topics.RESULTS):
                results[msg.candidate_id] = msg
    assert sorted(results) == [0, 1, 2]
    assert [Outcome(results[k].reason) for k in range(3)] == [Outcome(s.reason) for s in chosen]
    assert frames == {f"{response.plan_id}/candidate_{k}": recorded_joint_states(results[k]) for k in range(3)}
    assert frames[f"{response.plan_id}/candidate_0"] == STEPS // 10


def _f_by_hand(msg, w) -> float:
    """Eqs 22-26 evaluated in the test from a recorded RolloutResult: (max^2 + mean^2) / w per force set."""
    sets = dict(zip(msg.set_names, np.asarray(msg.set_values).reshape(len(msg.set_names), -1), strict=True))
    total = 0.0
    for values, weight in ((sets["k_c"], w["w_x"]), (sets["k_tau"], w["w_tau"]), (sets["k_a"], w["w_a"])):
        total += (values.max() ** 2 + values.mean() ** 2) / weight
    d = sets["k_delta"]
    total += (d.max() / w["w_delta"]) ** 2 + (d.mean() / w["w_delta"]) ** 2
    k = sets["k_kappa"]
    return total + k.max() ** 2 + k.mean() ** 2


def test_offline_rescore_of_the_recorded_plan(first_answer, tmp_path) -> None:
    from incision_planner.apps.rescore import rescore_bag
    from incision_planner.bag.reader import read_messages

    response, _ = first_answer
    same = rescore_bag(response.bag_path)
    by_id = {s.candidate_id: s for s in response.candidates}
    assert same["complete"] and same["optimal"]["candidate_id"] == response.optimal_candidate_id
    for row in same["candidates"]:
        if row["feasible"]:
            assert row["F"] == by_id[row["candidate_id"]].f
    weights = {"w_x": 1e-4, "w_tau": 3.0, "w_a": 1e-3, "w_delta": 0.5}
    out = tmp_path / "rescored.json"
    result = subprocess.run([str(executable("rescore")), response.bag_path, *[f"--weight={k}={v}" for k, v in
                             weights.items()], "--json", str(out)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    validate_plan(json.loads(out.read_text()))  # rescore --json follows plan.schema.json
    validate_plan(same)
    rescored = {row["candidate_id"]: row for row in json.loads(out.read_text())["candidates"]}
    in_bag = [topics.bag_topic(topics.RESULTS)]
    recorded = {m.candidate_id: m for topic, m, _ in read_messages(response.bag_path, in_bag)}
    for candidate_id, msg in recorded.items():
        if msg.reason == Outcome.FEASIBLE:
            assert rescored[candidate_id]["F"] == pytest.approx(_f_by_hand(msg, weights), rel=1e-12)


def test_a_weight_change_rescores_without_simulating(first_graph, first_answer) -> None:
    """Set the scorer's w_x parameter: it re-publishes the plan's scores with the new F, and no job is sent."""
    from incision_msgs_py.msg import PlanScores, RolloutJob
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    _, client = first_graph
    response, _ = first_answer
    scores: list = []
    jobs: list = []
    client.node.create_subscription(PlanScores, topics.SCORES, scores.append, topics.PLAN_SCENE_QOS)
    client.node.create_subscription(RolloutJob, topics.JOBS, jobs.append, topics.STREAM)
    setter = client.node.create_client(SetParameters, "/scorer/set_parameters")
    assert client.spin_until(setter.service_is_ready, 30)
    value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=0.5)
    future = setter.call_async(SetParameters.Request(parameters=[Parameter(name="w_x", value=value)]))
    assert client.spin_until(future.done, 30) and future.result().results[0].successful

    def rescored() -> bool:
        return any(s.plan_id == response.plan_id and s.weights.w_x == 0.5 and s.complete for s in scores)

    assert client.spin_until(rescored, 30)
    latest = [s for s in scores if s.plan_id == response.plan_id and s.weights.w_x == 0.5][-1]
    from incision_planner.bag.reader import read_messages

    recorded = {m.candidate_id: m for _, m, _ in read_messages(response.bag_path, [topics.bag_topic(topics.RESULTS)])}
    weights = {"w_x": 0.5, "w_tau": 2.0, "w_a": 0.15, "w_delta": 0.001}
    for score in latest.candidates:
        if score.feasible:
            assert score.f == pytest.approx(_f_by_hand(recorded[score.candidate_id], weights), rel=1e-12)
    assert not jobs
    # a bad value is refused with the parameter named
    bad = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=-1.0)
    future = setter.call_async(SetParameters.Request(parameters=[Parameter(name="w_tau", value=bad)]))
    assert client.spin_until(future.done, 30)
    refused = future.result().results[0]
    assert not refused.successful and "w_tau" in refused.reason


def test_without_workers_a_fresh_planner_errs_then_replay_reproduces_the_answer(first_answer, tmp_path) -> None:
    """A second graph, no workers at first: (1) called before any scene, the error names the missing topics;
    (2) with the scene replayed from the first plan's bag but no worker, an error after a bounded wait;
    (3) with two workers started, the same answer as the first graph, bit for bit."""
    from incision_msgs_py.srv import PlanIncision

    response, _ = first_answer
    domain = private_domain()
    graph = LocalGraph(workers=0, log_dir=tmp_path / "logs", planner_params=[*PLANNER, "no_worker_timeout_s:=2.0"],
                       simulator_params=[f"engine:={ENGINE}"], env=graph_env(domain))
    graph.start()
    client = Client(domain, "replay_test_client")
    try:
        early = client.call(PlanIncision.Request(), timeout_s=60)
        assert not early.success
        assert topics.SCENE_FORBIDDEN in early.message and topics.SCENE_PATH in early.message

        replay = subprocess.run(
            [str(executable("replay")), response.bag_path, "--scene", "--wait-subscribers", "1", "--hold", "3"],
            env={**os.environ, **graph_env(domain)}, timeout=120, capture_output=True, text=True,
        )
        assert replay.returncode == 0, replay.stderr
        started = time.monotonic()
        lonely = client.call(PlanIncision.Request(), timeout_s=60)
        assert not lonely.success and "no simulator worker" in lonely.message
        assert time.monotonic() - started < 30

        graph.start_worker("simulator_a")
        graph.start_worker("simulator_b")
        client.wait_for_workers({"/simulator_a", "/simulator_b"})
        again = client.call(PlanIncision.Request(), timeout_s=900)
        assert again.success, again.message
        assert again.optimal_candidate_id == response.optimal_candidate_id
        for a, b in zip(again.candidates, response.candidates, strict=True):
            assert a.reason == b.reason
            assert (a.f == b.f) or (math.isnan(a.f) and math.isnan(b.f))
    finally:
        client.close()
        graph.stop()


def test_killing_a_worker_mid_plan_still_yields_every_candidate(first_answer, tmp_path) -> None:
    """SIGKILL one of two workers once the plan is under way: its jobs go to the other, every candidate is
    answered, and the scores are those of the undisturbed plan. The reference engine keeps each rollout long
    enough (about a second) for the kill to land mid-plan."""
    from incision_msgs_py.srv import PlanIncision

    response, _ = first_answer
    domain = private_domain()
    graph = LocalGraph(workers=2, log_dir=tmp_path / "logs", planner_params=[*PLANNER, "worker_timeout_s:=1.5"],
                       simulator_params=["engine:=reference"], env=graph_env(domain))
    graph.start()
    client = Client(domain, "kill_test_client")
    try:
        client.publish_scene(scene_for_test())
        client.wait_for_planner_scene()
        client.wait_for_workers({"/simulator_1", "/simulator_2"})
        future = client.call_async(PlanIncision.Request())
        assert client.spin_until(lambda: any(p.done >= 4 for p in client.progress), 300)
        victim = graph.process("simulator_1")
        victim.popen.send_signal(signal.SIGKILL)
        victim.popen.wait(timeout=10)
        assert client.spin_until(future.done, 900)
        answer = future.result()
        assert answer.success, answer.message
        assert max(p.done for p in client.progress) == 60
        assert not any(s.reason == Outcome.NOT_EVALUATED for s in answer.candidates)
        for a, b in zip(answer.candidates, response.candidates, strict=True):
            # bit-identical with the same engine; the fast engine agrees with the reference to 1e-6 (issue 4)
            assert a.reason == b.reason
            assert (math.isnan(a.f) and math.isnan(b.f)) or a.f == pytest.approx(b.f, rel=1e-6)
        log = (tmp_path / "logs" / "planner.log").read_text()
        assert "re-assigned" in log
    finally:
        client.close()
        graph.stop()
