"""The scene hand-over's pieces without a graph: the planner's scene status of what it holds, the scene inputs a
RecordPlan request hands the recorder (by topic, whatever the namespace), and a recorder's exit in words."""

from __future__ import annotations

import signal

import numpy as np
from builtin_interfaces.msg import Time

from incision_planner.bag.cdr import serialize_exact
from incision_planner.ros.convert import array_to_cloud, array_to_pose_array
from incision_planner.ros.recording.node import handed_scene
from incision_planner.ros.recording.process import exit_reason
from incision_planner.ros.scene_inputs import HeldInput, scene_status, serialized_input
from incision_planner.ros.scene_status import input_key, input_size

STAMP = Time(sec=1_767_225_600, nanosec=250)


def held(topic: str, msg: object, received_ns: int) -> HeldInput:
    return HeldInput(topic, msg, serialize_exact(msg), received_ns)


def test_the_status_lists_each_held_topic_and_what_is_missing() -> None:
    cloud = array_to_cloud(np.zeros((7, 3)), "base_link", STAMP, dtype=np.float64)
    poses = array_to_pose_array(np.tile([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], (4, 1)), "base_link", STAMP)
    inputs = [held("/or2/scene/forbidden", cloud, 5_000_000_001)]
    status = scene_status(inputs, ["/or2/scene/forbidden", "/or2/scene/path"], Time(sec=9))
    assert list(status.topics) == ["/or2/scene/forbidden"] and list(status.types) == ["sensor_msgs/msg/PointCloud2"]
    assert list(status.sizes) == [7]
    # a float64 x/y/z cloud: 4 bytes encapsulation, then the header, fields, ... and 7 * 24 bytes of points
    assert status.bytes[0] == len(serialize_exact(cloud)) and status.bytes[0] > 7 * 24
    assert (status.stamps[0].sec, status.stamps[0].nanosec) == (1_767_225_600, 250)
    assert (status.received[0].sec, status.received[0].nanosec) == (5, 1)
    assert list(status.missing) == ["/or2/scene/path"] and not status.ready
    assert status.header.frame_id == "base_link" and status.header.stamp.sec == 9

    inputs.append(held("/or2/scene/path", poses, 6_000_000_000))
    status = scene_status(inputs, ["/or2/scene/forbidden", "/or2/scene/path"], Time(sec=10))
    assert status.ready and not status.missing and list(status.sizes) == [7, 4]

    poses.header.frame_id = "world"  # frames that disagree: no one frame for the scene
    status = scene_status([*inputs[:1], held("/or2/scene/path", poses, 1)], ["/or2/scene/path"], Time())
    assert status.header.frame_id == "" and list(status.frame_ids) == ["base_link", "world"]


def test_a_key_tells_apart_messages_of_another_size_stamp_or_frame() -> None:
    cloud = array_to_cloud(np.zeros((3, 3)), "base_link", STAMP, dtype=np.float64)
    key = input_key(cloud, serialize_exact(cloud))
    assert key.size == 3 and key.stamp_ns == 1_767_225_600_000_000_250 and key.frame_id == "base_link"
    other = array_to_cloud(np.zeros((3, 3)), "base_link", Time(sec=1_767_225_600, nanosec=251), dtype=np.float64)
    assert input_key(other, serialize_exact(other)) != key
    bigger = array_to_cloud(np.zeros((4, 3)), "base_link", STAMP, dtype=np.float64)
    assert input_key(bigger, serialize_exact(bigger)).size == 4


def test_the_request_hands_the_recorder_the_bytes_and_arrival_times_by_topic() -> None:
    cloud = array_to_cloud(np.ones((5, 3)), "base_link", STAMP, dtype=np.float64)
    item = held("/or2/scene/forbidden", cloud, 1_767_225_601_000_000_007)
    handed = handed_scene([serialized_input(item)])
    assert handed == {"scene/forbidden": (serialize_exact(cloud), 1_767_225_601_000_000_007)}
    assert handed_scene([]) is None  # none handed: the recorder records its own latched copies


def test_a_recorders_exit_in_words() -> None:
    assert exit_reason(-signal.SIGKILL) == "was killed by signal SIGKILL"
    assert exit_reason(3) == "exited with status 3"
    assert exit_reason(0) == "exited with status 0"


def test_the_size_of_any_scene_input_is_its_points_or_its_first_list() -> None:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from std_msgs.msg import Header

    assert input_size(array_to_cloud(np.zeros((6, 3)), "base_link", STAMP, height=2)) == 6  # 2 rows of 3
    assert input_size(array_to_pose_array(np.zeros((5, 7)), "base_link", STAMP)) == 5
    # a message of another kind (the forbidden regions' names, a status list): its first list's entries
    assert input_size(DiagnosticArray(status=[DiagnosticStatus(), DiagnosticStatus()])) == 2
    assert input_size(Header()) == 0
