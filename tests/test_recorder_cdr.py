"""The recorder's JointState fast path: the exact CDR and the frame read from the bytes equal what the
generic walk over the deserialized message gives (bag/cdr.py), for every shape of a JointState."""

from __future__ import annotations

import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from incision_planner.bag.cdr import cdr_size, exact_cdr, exact_joint_state
from incision_planner.bag.errors import CdrError


def joint_state(frame: str, names: list[str], position: int, velocity: int, effort: int) -> JointState:
    msg = JointState(name=names, position=[0.5 * k for k in range(position)],
                     velocity=[-1.0 * k for k in range(velocity)], effort=[1e-3 * k for k in range(effort)])
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 345
    return msg


SHAPES = [
    ("plan_1/candidate_7", [f"joint_{k}" for k in range(7)] + ["tool_joint_1", "tool_joint_2"], 9, 0, 0),
    ("plan_1/optimum", ["a", "bb", "ccc"], 3, 3, 3),  # names of 1, 2, 3 chars: every string padding
    ("", [], 0, 0, 0),  # empty everything: no element alignment
    ("p/ü", ["x"], 0, 1, 0),  # a multi-byte frame; velocity alone
    ("abc", [], 1, 0, 2),  # frame of 4 bytes with its NUL: the name count right after, aligned
]


@pytest.mark.parametrize("shape", SHAPES, ids=[s[0] or "empty" for s in SHAPES])
def test_exact_joint_state_equals_the_generic_walk(shape) -> None:
    msg = joint_state(*shape)
    raw = bytes(serialize_message(msg))
    for data in (raw, raw + b"\xff" * 7):  # an rmw buffer longer than the message is cut the same
        exact, frame = exact_joint_state(data)
        assert frame == shape[0]
        assert exact == exact_cdr(msg, data)
        assert len(exact) == cdr_size(msg)


def test_a_truncated_joint_state_is_refused() -> None:
    raw = bytes(serialize_message(joint_state(*SHAPES[0])))
    with pytest.raises(CdrError):
        exact_joint_state(raw[: len(raw) // 2])
    with pytest.raises(CdrError, match="encapsulation"):
        exact_joint_state(b"\x00\x00" + raw[2:])


# The recorder's owner of every other plan message: the plan_id right after the header, read from the bytes.
def _plan_messages():
    from incision_msgs_py.msg import PlanProgress, PlanScene, PlanScores, RecordingStatus, RolloutJob, RolloutResult

    return [PlanProgress, PlanScene, PlanScores, RecordingStatus, RolloutJob, RolloutResult]


@pytest.mark.parametrize("frame", ["", "a", "ab", "abc", "base_link", "ü/ß"])  # every padding after the frame
@pytest.mark.parametrize("plan_id", ["", "plan_20261217_001619_2", "p"])
def test_the_plan_id_after_the_header_equals_the_deserialized_field(frame: str, plan_id: str) -> None:
    from incision_planner.bag.cdr import starts_with_header_and_string, string_after_header

    for msg_type in _plan_messages():
        assert starts_with_header_and_string(msg_type, "plan_id"), msg_type.__name__
        msg = msg_type(plan_id=plan_id)
        msg.header.frame_id = frame
        msg.header.stamp.sec = 7
        assert string_after_header(serialize_message(msg)) == plan_id


def test_types_without_a_leading_header_and_plan_id_are_told_apart() -> None:
    from incision_msgs_py.msg import PlannerSession, WorkerStatus
    from visualization_msgs.msg import MarkerArray

    from incision_planner.bag.cdr import starts_with_header_and_string

    # WorkerStatus: header then `worker`; PlannerSession: header then `session_id`; no header at all
    assert not starts_with_header_and_string(WorkerStatus, "plan_id")
    assert not starts_with_header_and_string(PlannerSession, "plan_id")
    assert not starts_with_header_and_string(MarkerArray, "plan_id")
    assert not starts_with_header_and_string(JointState, "plan_id")


def test_a_truncated_header_string_is_refused() -> None:
    from incision_msgs_py.msg import RolloutJob

    from incision_planner.bag.cdr import string_after_header

    msg = RolloutJob(plan_id="plan_1")
    raw = bytes(serialize_message(msg))
    with pytest.raises(CdrError, match="no header and string"):
        string_after_header(raw[:14])


# A worker's JointStates, serialized with numpy: the bytes of rclpy's serialization of the same messages.
@pytest.mark.parametrize("shape", SHAPES, ids=[s[0] or "empty" for s in SHAPES])
def test_joint_state_cdrs_equal_rclpys_serialization(shape) -> None:
    import numpy as np

    from incision_planner.bag.cdr import joint_state_cdrs, serialize_exact

    frame, names = shape[0], shape[1]
    stamps = np.array([0, 10_000_000, 2_500_000_000, 1_999_999_999_999])  # s and ns parts, past one second
    positions = np.arange(len(stamps) * len(names), dtype=float).reshape(len(stamps), len(names)) * 0.25 - 1.0
    got = joint_state_cdrs(frame, names, stamps, positions)
    assert len(got) == len(stamps)
    for data, stamp, q in zip(got, stamps, positions, strict=True):
        msg = JointState(name=names, position=[float(x) for x in q])
        msg.header.frame_id = frame
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(stamp // 10**9), int(stamp % 10**9)
        assert data == serialize_exact(msg)
        assert exact_joint_state(data) == (data, frame)


def test_joint_state_cdrs_of_a_rollout_without_states_is_empty() -> None:
    """A candidate excluded before its rollout (unreachable, no IK) records no state: nothing to publish (this
    once raised in the worker's rollout thread and stopped the worker)."""
    import numpy as np

    from incision_planner.bag.cdr import joint_state_cdrs

    assert joint_state_cdrs("plan_1/candidate_3", SHAPES[0][1], np.zeros(0), np.zeros((0, 9))) == []
