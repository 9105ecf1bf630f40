"""The bench's completeness check of a recorded plan's bag (apps/bench_graph.bag_trajectories_differ): a bag the
recorder's expansion wrote from the workers' trajectories passes; one row short, one value changed or a stamp
shifted is named."""

from __future__ import annotations

import array

import numpy as np
from builtin_interfaces.msg import Time
from incision_msgs_py.msg import RolloutJob, RolloutTrajectory
from rclpy.serialization import deserialize_message, serialize_message

from incision_planner.apps.bench_graph import bag_trajectories_differ
from incision_planner.bag.writer import BagWriter
from incision_planner.ros import topics
from incision_planner.ros.recording.expand import PlanTimeline, TrajectoryExpander
from incision_planner.ros.simulator_node import trajectory_msg

NAMES = ["a", "b", "c"]


def sent_trajectories() -> dict[str, RolloutTrajectory]:
    rng = np.random.default_rng(5)
    sent = {}
    for candidate_id, optimum, rows in ((0, False, 4), (1, False, 0), (0, True, 4)):
        job = RolloutJob(plan_id="p", candidate_id=candidate_id, publish_optimum=optimum)
        frame = "p/optimum" if optimum else f"p/candidate_{candidate_id}"
        sent[frame] = trajectory_msg(job, frame, NAMES, np.arange(rows) * 0.5, rng.normal(size=(rows, 3)), 2.0,
                                     Time())
    return sent


def write_bag(path, sent: dict[str, RolloutTrajectory], drop_last_row_of: str = "") -> None:
    expander = TrajectoryExpander(PlanTimeline(10**18))
    with BagWriter(path) as bag:
        for row in (topics.ROLLOUT_JOINT_STATES, topics.OPTIMAL_JOINT_STATES):
            bag.add_topic(topics.bag_topic(row), "sensor_msgs/msg/JointState")
        for frame, msg in sent.items():
            _, messages = expander.expand(bytes(serialize_message(msg)), "", 2)
            if frame == drop_last_row_of:
                messages = messages[:-1]
            for message in messages:
                bag.write(topics.bag_topic(message.topic), message.data, message.log_time_ns)


def copy(msg: RolloutTrajectory) -> RolloutTrajectory:
    return deserialize_message(serialize_message(msg), RolloutTrajectory)


def test_a_bag_of_what_the_workers_sent_passes(tmp_path) -> None:
    sent = sent_trajectories()
    write_bag(tmp_path / "bag", sent)
    assert bag_trajectories_differ(tmp_path / "bag", sent) == ""


def test_a_missing_row_a_changed_value_and_a_shifted_stamp_are_named(tmp_path) -> None:
    sent = sent_trajectories()
    write_bag(tmp_path / "short", sent, drop_last_row_of="p/candidate_0")
    assert bag_trajectories_differ(tmp_path / "short", sent) == (
        "p/candidate_0: 3 JointStates in the bag, the worker sent 4 rows")
    write_bag(tmp_path / "bag", sent)
    changed = {**sent, "p/optimum": copy(sent["p/optimum"])}
    changed["p/optimum"].positions[5] += 1e-15
    assert bag_trajectories_differ(tmp_path / "bag", changed) == (
        "p/optimum: the bag's joint positions differ from the worker's")
    shifted = {**sent, "p/candidate_0": copy(sent["p/candidate_0"])}
    shifted["p/candidate_0"].times_s = array.array("d", [0.0, 0.5, 1.0, 1.500000001])
    assert bag_trajectories_differ(tmp_path / "bag", shifted) == (
        "p/candidate_0: the bag's stamps are not the worker's simulated times after one offset")
    assert bag_trajectories_differ(tmp_path / "bag", {"p/optimum": sent["p/optimum"]}).startswith(
        "JointStates of frames no worker sent: ['p/candidate_0']")
