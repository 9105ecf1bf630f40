"""The recorder's expansion of a worker's RolloutTrajectory (ros/recording/expand.py): the bag's JointState rows
are the rows the worker sent (names, order, values), /tf is pinocchio's forward kinematics of the project's URDF at
the same stamps, /tf_static comes once, and every candidate lies in its own slot of the plan's one time base."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from builtin_interfaces.msg import Time
from incision_msgs_py.msg import RolloutJob
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState

from incision_planner.bag.cdr import serialize_exact
from incision_planner.core.scene import builtin_scene
from incision_planner.core.urdf import chain_urdf
from incision_planner.ros import topics
from incision_planner.ros.recording.expand import PlanTimeline, TrajectoryExpander
from incision_planner.ros.simulator_node import trajectory_msg

T0 = 1_797_870_433_689_062_946  # the plan's wall-clock start, ns
SLOT_S = 10.0  # steps x dt
CHAIN = builtin_scene().settings.chain.build()
URDF = chain_urdf(CHAIN)
NAMES = list(CHAIN.joint_names)
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def trajectory(candidate_id: int, rows: int, optimum: bool = False, seed: int = 0) -> tuple[bytes, np.ndarray,
                                                                                              np.ndarray]:
    """A worker's RolloutTrajectory CDR of ``rows`` rows every 0.02 s, and its times (s) and positions (rad)."""
    rng = np.random.default_rng(seed)
    times = np.arange(rows) * 0.02
    q = rng.uniform(-2.0, 2.0, size=(rows, len(NAMES)))
    job = RolloutJob(plan_id="plan_7", candidate_id=candidate_id, publish_optimum=optimum)
    frame = "plan_7/optimum" if optimum else f"plan_7/candidate_{candidate_id}"
    msg = trajectory_msg(job, frame, NAMES, times, q, SLOT_S, Time(sec=1, nanosec=2))
    return bytes(serialize_message(msg)), times, q


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def link_positions(transforms) -> dict[str, np.ndarray]:
    """Each child frame's origin in base_link, chained from one TFMessage's transforms and the static ones."""
    edges = {}
    for t in transforms:
        r, v = t.transform.rotation, t.transform.translation
        edges[t.child_frame_id] = (t.header.frame_id, pin.SE3(pin.Quaternion(r.w, r.x, r.y, r.z).matrix(),
                                                              np.array([v.x, v.y, v.z])))
    poses = {"base_link": pin.SE3.Identity()}

    def pose(link: str) -> pin.SE3:
        if link not in poses:
            parent, placement = edges[link]
            poses[link] = pose(parent) * placement
        return poses[link]

    return {link: pose(link).translation for link in edges}


def test_a_rollout_expands_into_the_rows_it_carried_and_their_transforms() -> None:
    data, times, q = trajectory(candidate_id=3, rows=25)
    expander = TrajectoryExpander(PlanTimeline(T0))
    sent, out = expander.expand(data, URDF, candidate_count=5)
    assert sent.candidate_id == 3 and not sent.optimum
    states = [m for m in out if m.topic == topics.ROLLOUT_JOINT_STATES]
    statics = [m for m in out if m.topic == topics.TF_STATIC]
    tfs = [m for m in out if m.topic == topics.TF]
    assert len(states) == len(tfs) == 25 and len(statics) == 1
    assert {m.topic for m in out} == {topics.ROLLOUT_JOINT_STATES, topics.TF, topics.TF_STATIC}
    static = TYPESTORE.deserialize_cdr(statics[0].data, topics.TF_MESSAGE).transforms
    # the URDF's one fixed joint: the tip on the last tool link
    assert [(t.header.frame_id, t.child_frame_id) for t in static] == [(f"{NAMES[-1]}_link", "tool_tip")]
    assert statics[0].log_time_ns == stamp_ns(static[0].header.stamp) == T0
    model = pin.buildModelFromXML(URDF)
    pin_data = model.createData()
    for k, (state_message, tf_message) in enumerate(zip(states, tfs, strict=True)):
        state = deserialize_message(state_message.data, JointState)
        assert state_message.data == serialize_exact(state)  # exact-length CDR
        assert list(state.name) == NAMES and state.header.frame_id == "plan_7/candidate_3"
        assert list(state.position) == list(q[k]) and not state.velocity and not state.effort
        # the candidate's slot: start + 3 slots + the row's simulated time, stamped and logged alike
        expected = T0 + 3 * round(SLOT_S * 1e9) + round(times[k] * 1e9)
        assert stamp_ns(state.header.stamp) == state_message.log_time_ns == expected
        transforms = TYPESTORE.deserialize_cdr(tf_message.data, topics.TF_MESSAGE).transforms
        assert tf_message.log_time_ns == expected
        assert {stamp_ns(t.header.stamp) for t in transforms} == {expected}
        positions = link_positions(list(transforms) + list(static))
        pin.forwardKinematics(model, pin_data, np.array(state.position))
        pin.updateFramePlacements(model, pin_data)
        for link, position in positions.items():
            np.testing.assert_allclose(position, pin_data.oMf[model.getFrameId(link)].translation, rtol=0,
                                       atol=1e-9)
        assert len(positions) == len(NAMES) + 1  # every moving link and the tip


def test_candidates_lie_one_after_another_and_the_optimum_comes_last() -> None:
    """Whatever order rollouts end in, candidate k is in slot k, the optimum in the slot after the last; a plan's
    /tf_static is written once."""
    expander = TrajectoryExpander(PlanTimeline(T0))
    slot = round(SLOT_S * 1e9)
    frames: dict[str, list[tuple[str, int, int]]] = {}
    statics = 0
    for candidate_id, optimum in ((2, False), (0, False), (1, False), (1, True)):
        data, _, _ = trajectory(candidate_id, rows=10 + candidate_id, optimum=optimum, seed=candidate_id)
        _, out = expander.expand(data, URDF, candidate_count=3)
        statics += sum(m.topic == topics.TF_STATIC for m in out)
        for m in out:
            if m.topic == topics.TF_STATIC:
                continue
            if m.topic == topics.TF:
                stamp = stamp_ns(TYPESTORE.deserialize_cdr(m.data, topics.TF_MESSAGE).transforms[0].header.stamp)
                frame = "tf"
            else:
                state = deserialize_message(m.data, JointState)
                stamp, frame = stamp_ns(state.header.stamp), state.header.frame_id
            frames.setdefault(frame, []).append((m.topic, stamp, m.log_time_ns))
    assert statics == 1
    for k in range(3):
        stamps = [s for _, s, _ in frames[f"plan_7/candidate_{k}"]]
        assert T0 + k * slot <= min(stamps) and max(stamps) < T0 + (k + 1) * slot
    optimum = frames["plan_7/optimum"]
    assert {topic for topic, _, _ in optimum} == {topics.OPTIMAL_JOINT_STATES}
    assert min(s for _, s, _ in optimum) == T0 + 3 * slot
    for frame, rows in frames.items():
        if frame == "tf":
            continue
        stamps, logs = [s for _, s, _ in rows], [t for _, _, t in rows]
        assert stamps == logs and all(np.diff(stamps) > 0), frame  # never backwards within a frame


def test_a_rollout_without_rows_writes_nothing() -> None:
    data, _, _ = trajectory(candidate_id=0, rows=0)
    assert TrajectoryExpander(PlanTimeline(T0)).expand(data, URDF, 1)[1] == []


def test_a_malformed_trajectory_is_named() -> None:
    job = RolloutJob(plan_id="plan_7", candidate_id=4)
    msg = trajectory_msg(job, "plan_7/candidate_4", NAMES, np.arange(3) * 0.1, np.zeros((3, len(NAMES))), SLOT_S,
                         Time())
    msg.positions = msg.positions[:-1]
    with pytest.raises(ValueError, match=r"plan plan_7 trajectory plan_7/candidate_4: 26 positions for 3 rows of 9"):
        TrajectoryExpander(PlanTimeline(T0)).expand(bytes(serialize_message(msg)), URDF, 5)


def test_a_bag_is_complete_with_every_result_and_a_successful_plan_s_optimum_trajectory() -> None:
    from incision_msgs_py.msg import CandidateScore, PlanResult

    from incision_planner.ros.recording.node import _Recording

    recording = _Recording(bag=None, expander=TrajectoryExpander(PlanTimeline(T0)), last_owned=0.0)  # no bag needed
    recording.result = PlanResult(success=True, candidates=[CandidateScore(candidate_id=k) for k in (0, 1, 2)])
    recording.candidates = {1}
    assert recording.lacks() == "the rollout results of candidates [0, 2] and the optimum's trajectory"
    recording.candidates |= {0, 2}
    assert recording.lacks() == "the optimum's trajectory"
    recording.optimum_written = True
    assert recording.lacks() == ""
    recording.optimum_written, recording.result.success = False, False  # a failed plan has no optimum to wait for
    assert recording.lacks() == ""
