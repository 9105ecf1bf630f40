"""Records plans' traffic to MCAP bags (rosbag2 layout): a node in a process of its own, which the planner starts.

The planner asks it to open a plan's bag (``<node>/record``, RecordPlan) before the plan starts and answers its
caller once the plan is scored; the recorder drains the plan's traffic, closes the bag once its PlanResult,
every candidate's rollout result (and a successful plan's optimum trajectory) are in and the plan has been quiet
for ``quiet_s`` (else cut short ``result_wait_s`` after the PlanResult), then writes the report, and says so on
:data:`topics.RECORDING`.
Messages are written as they travelled (raw subscriptions), under their names on the graph (``/or2/...`` in
namespace ``/or2``); the plan scene and the result cut to their exact CDR length. The workers' trajectories (one
message per rollout) are expanded here into the JointState streams and ``/tf`` (:mod:`.expand`). The latest
message of each latched scene topic is kept; the volatile topics are subscribed only while a bag is open, the
trajectories (a volatile reader) from the start. Why each of these: ``doc/design.md`` (The recorder).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from incision_msgs_py.msg import PlanResult, PlanScene, RecordingStatus, RolloutResult, SerializedInput
from incision_msgs_py.srv import RecordPlan
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String

from ...bag.cdr import (
    exact_cdr,
    serialize_exact,
    stamps_of,
    starts_with_header_and_string,
    string_after_header,
    trim_cdr,
)
from ...bag.errors import BagError, CdrError
from ...bag.writer import BagLimits, BagWriter
from ...planning.parameters import param
from .. import topics
from ..convert import cloud_to_array
from ..messages import plan_scene_to_core, weights_from_msg
from ..params import declare_parameters
from ..runtime import spin_node
from .expand import PlanTimeline, TrajectoryExpander
from .report import Trajectory, write_plan_report

# Everything a plan's bag holds: the topic table.
RECORDED = topics.RECORDED
# What the recorder subscribes to: the recorded rows it writes as received, and the trajectories it expands into
# the others.
_SUBSCRIBED = tuple(t for t in RECORDED if not t.expanded) + tuple(
    t for t in topics.TOPICS if t.name == topics.ROLLOUT_TRAJECTORIES)
# Subscribed only while a bag is open (see the module's docstring): every volatile topic (jobs, progress,
# heartbeats), whose messages before a bag opens no bag could hold anyway.
# The trajectories' (volatile) reader is there from the start: the workers publish them only for recorded plans,
# so it costs an unrecorded plan nothing, and one made when a bag opens may not yet have matched the workers that
# a freshly restarted recorder's graph does not show (its wait covers only the publishers it sees): it missed a
# plan's optimum trajectory. A bag's opening waits for its matches as for the others' (the first plan of a fresh
# recorder needs that wait).
_FROM_THE_START_VOLATILE = {topics.ROLLOUT_TRAJECTORIES}
_WHILE_RECORDING = {t.name for t in _SUBSCRIBED if (t.stream or t.qos.durability == DurabilityPolicy.VOLATILE)
                    and t.name not in _FROM_THE_START_VOLATILE}
# State topics (latched, depth 1) as opposed to the worker streams that only keep a history for late readers.
_LATCHED_TOPICS = {t.name for t in RECORDED if t.qos.durability == topics.LATCHED.durability and t.qos.depth <= 16}
_SCENES = {t.name for t in topics.SCENE_INPUTS}
_SCENE_AND_ROBOT = _SCENES | {topics.ROBOT_DESCRIPTION}  # a bag starts with them
# Topics whose messages name their plan in a ``plan_id`` right after the header (read from the bytes).
_PLAN_ID_AFTER_HEADER = {t.name for t in _SUBSCRIBED if isinstance(t.type, type)
                         and starts_with_header_and_string(t.type, "plan_id")}


@dataclass(frozen=True)
class RecorderConfig:
    """The recorder's ROS parameters.

    write_report : draw each plan's report next to its bag once the bag is closed.
    quiet_s : a plan's bag closes once its PlanResult is in and no message of the plan has arrived for this long, s.
    max_wait_s : ... or, cut short (``bag_complete`` false), this long after its PlanResult while its messages
        still arrive, s (generous: on a loaded machine the recorder may trail a plan by minutes).
    match_wait_s : at most this long, a bag's opening waits for its stream readers to match the workers, s.
    result_wait_s : a drained bag that still lacks a candidate's rollout result (or the optimum's trajectory) is cut
        short this long after its PlanResult, s.
    max_bag_bytes, min_free_bytes : every bag's disk bounds (:class:`..bag.writer.BagLimits`, 0 = none): reaching
        one stops that plan's recording, and its status says so (the planner's parameters of the same names).
    """

    write_report: bool = param(True, "draw each plan's report next to its bag once the bag is closed")
    quiet_s: float = param(0.5, "a bag closes once its PlanResult is in and its plan has been quiet this long", "s",
                           low=0.0)
    max_wait_s: float = param(900.0, "a bag is cut short this long after its PlanResult while its messages still "
                                     "arrive", "s", low=0.0)
    match_wait_s: float = param(2.0, "at most this long, a bag's opening waits for its stream readers to match",
                                "s", low=0.0)
    result_wait_s: float = param(30.0, "a drained bag still lacking a rollout result is cut short this long after "
                                       "its PlanResult", "s", low=0.0)
    max_bag_bytes: int = param(0, "every bag's size limit (0 = none)", "bytes", low=0)
    min_free_bytes: int = param(0, "free space the bags' file system keeps (0 = none)", "bytes", low=0)

    def limits(self) -> BagLimits:
        return BagLimits(max_bytes=self.max_bag_bytes, min_free_bytes=self.min_free_bytes)


@dataclass
class _Recording:
    """One plan's open bag and what its report needs (the plan's own messages, deserialized)."""

    bag: BagWriter
    expander: TrajectoryExpander  # the plan's trajectories -> its JointState streams and /tf
    last_owned: float  # time.monotonic() when a message naming the plan last arrived, s
    last_owned_tick: int = 0  # ... and the close timer's tick count then
    answered_at: float | None = None  # ... when its PlanResult arrived
    scene: PlanScene | None = None
    tumour: bytes | None = None  # the tumour cloud's CDR the plan planned with (its report's), if any
    scene_handed: bool = False  # its scene inputs are the planner's (written at the start), not this recorder's
    result: PlanResult | None = None
    optimum: dict[int, np.ndarray] = field(default_factory=dict)  # simulated ns -> joint positions (n + m,) rad
    candidates: set[int] = field(default_factory=set)  # the candidate ids of the rollout results written
    optimum_written: bool = False  # the optimum's trajectory is in

    def missing_results(self) -> list[int]:
        """The candidates of the plan's result whose rollout result the bag does not hold (yet)."""
        assert self.result is not None
        return sorted({score.candidate_id for score in self.result.candidates} - self.candidates)

    def lacks(self) -> str:
        """What the bag still lacks of its plan ("": nothing): the rollout results of the candidates of its result,
        and a successful plan's optimum trajectory (its worker sends it just before the optimum's result)."""
        assert self.result is not None
        missing = self.missing_results()
        parts = [f"the rollout results of candidates {missing[:10]}"] if missing else []
        if self.result.success and not self.optimum_written:
            parts.append("the optimum's trajectory")
        return " and ".join(parts)


class RecorderNode(Node):
    """The recorder: raw subscriptions feeding the bags of the plans being recorded."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("planner_recorder", **kwargs)
        self.config: RecorderConfig = declare_parameters(self, RecorderConfig)
        self._plans: dict[str, _Recording] = {}
        self._last_latched: dict[str, tuple[bytes, int]] = {}
        # The forbidden clouds of the last plan scenes that carried one, by (session id, plan id), oldest first.
        self._clouds: dict[tuple[str, str], PointCloud2] = {}
        # every subscribed row has a message class (the rows given by type name are the recorder's own: /tf)
        self._types = {t.name: t.type for t in _SUBSCRIBED if isinstance(t.type, type)}
        self._qos = {t.name: t.qos for t in _SUBSCRIBED}
        # Each row's name in the bag: fully qualified as on the graph (this node's namespace and remapping rules)
        self._bag_names = {t.name: self.resolve_topic_name(topics.recorded_name(t.name)) for t in RECORDED}
        self._reports: list[threading.Thread] = []
        self._recording_subscriptions: list[tuple[str, Any]] = []
        self._ticks = 0
        # the volatile readers made at the start: a bag's opening waits for their matches too
        self._volatile_from_the_start: list[tuple[str, Any]] = []
        for topic in _SUBSCRIBED:
            if topic.name in _FROM_THE_START_VOLATILE:
                self._volatile_from_the_start.append(
                    (topic.name, self._subscribe(topic.name, self._types[topic.name], volatile=True)))
            elif topic.name not in _WHILE_RECORDING:
                self._subscribe(topic.name, self._types[topic.name])
        self._status = self.create_publisher(RecordingStatus, topics.RECORDING, topics.PLAN_SCENE_QOS)
        self.create_service(RecordPlan, "~/record", self._on_record)
        # The close check runs only while a bag is open: each tick of an idle 20 Hz timer cost a wake-up of the
        # executor (about 1 ms of CPU) on the workers' cores.
        self._close_timer = self.create_timer(0.05, self._close_finished)
        self._close_timer.cancel()

    # ------------------------------------------------------------------ receiving
    def _subscribe(self, name: str, msg_type: type, volatile: bool = False) -> Any:
        qos = self._qos[name]
        # A deep reader queue: the recorder must not lose messages while it is behind (latched topics have
        # writer depth 1, but a burst of markers must still be recorded one by one).
        deep = QoSProfile(history=qos.history, depth=max(qos.depth, 5000), reliability=qos.reliability,
                          durability=DurabilityPolicy.VOLATILE if volatile else qos.durability)
        return self.create_subscription(msg_type, name, lambda data: self._receive(name, data), deep, raw=True)

    def _subscribe_while_recording(self) -> None:
        """Subscribe to the topics of :data:`_WHILE_RECORDING` (volatile readers, see the module's docstring) and
        wait, at most ``match_wait_s``, until each of these readers and of those made at the start (the
        trajectories') has matched every publisher of its topic that the graph shows."""
        if self._recording_subscriptions:
            return
        self._recording_subscriptions = [(t.name, self._subscribe(t.name, self._types[t.name], volatile=True))
                                      for t in _SUBSCRIBED if t.name in _WHILE_RECORDING]
        readers = self._recording_subscriptions + self._volatile_from_the_start
        deadline = time.monotonic() + self.config.match_wait_s
        while time.monotonic() < deadline and any(sub.get_publisher_count() < self.count_publishers(name)
                                                  for name, sub in readers):
            time.sleep(0.01)  # discovery runs in the middleware's threads

    def _receive(self, topic: str, data: bytes) -> None:
        now = time.time_ns()
        if topic in _LATCHED_TOPICS:
            self._last_latched[topic] = (bytes(data), now)
        scene, filled = None, False
        if topic == topics.PLAN_SCENE:  # read even when nothing is recorded: a later plan may name its cloud
            scene = deserialize_message(bytes(data), PlanScene)
            filled = self._fill_cloud(scene)
        if not self._plans:
            return
        if topic == topics.ROLLOUT_TRAJECTORIES:  # the bulk of a plan: written expanded
            self._expand(bytes(data))
            return
        msg: Any = None
        owner: str | None
        if scene is not None:  # a bag's plan scene holds its cloud, whichever plan scene carried it
            msg, owner = scene, scene.plan_id
            exact = serialize_exact(scene) if filled else exact_cdr(scene, data)
        elif topic == topics.PLAN_RESULT:  # one per plan, and the report's: read
            msg = deserialize_message(bytes(data), PlanResult)
            exact, owner = exact_cdr(msg, data), msg.plan_id
        else:  # as it travelled (see the module's docstring); its plan from its bytes, if it names one
            exact = bytes(data)
            owner = string_after_header(exact) if topic in _PLAN_ID_AFTER_HEADER else None
        for plan_id in [p for p in self._plans if not owner or owner == p]:
            if not (topic in _SCENES and self._plans[plan_id].scene_handed):  # (then the plan's own: at its start)
                self._write(plan_id, topic, exact, now)
        recording = self._plans.get(owner) if owner else None
        if recording is None or topic == topics.WORKER_STATUS:  # heartbeats never stop: not plan traffic
            return
        recording.last_owned, recording.last_owned_tick = time.monotonic(), self._ticks
        if topic == topics.PLAN_RESULT:
            recording.result, recording.answered_at = msg, recording.last_owned
        elif topic == topics.PLAN_SCENE:
            recording.scene = msg
        elif topic == topics.RESULTS:  # a bag is complete with every candidate's result (see _close_finished)
            recording.candidates.add(deserialize_message(exact, RolloutResult).candidate_id)

    def _expand(self, data: bytes) -> None:
        """A worker's trajectory: its rows into its plan's bag as JointStates and /tf (:mod:`.expand`)."""
        try:
            plan_id = string_after_header(data)
        except CdrError as error:
            self.get_logger().error(f"a trajectory not recorded: {error}")
            return
        recording = self._plans.get(plan_id)
        if recording is None:
            return
        description = self._last_latched.get(topics.ROBOT_DESCRIPTION)
        urdf = deserialize_message(description[0], String).data if description else ""
        count = recording.scene.candidate_count if recording.scene is not None else 0
        try:
            trajectory, messages = recording.expander.expand(data, urdf, count)
        except ValueError as error:
            self.get_logger().error(f"plan {plan_id}: a trajectory not recorded: {error}")
            return
        for message in messages:
            if plan_id not in self._plans:  # a write failed: the bag was closed (its status says why)
                return
            self._write(plan_id, message.topic, message.data, message.log_time_ns)
        recording.last_owned, recording.last_owned_tick = time.monotonic(), self._ticks
        if trajectory.optimum:  # the report's trajectory, in simulated time
            recording.optimum_written = True
            q = np.frombuffer(trajectory.positions, dtype=float).reshape(len(trajectory.times_s), -1)
            recording.optimum = {int(t): row for t, row in zip(stamps_of(trajectory.times_s), q, strict=True)}

    def _fill_cloud(self, scene: PlanScene) -> bool:
        """Give ``scene`` (just received, this recorder's own copy) its forbidden cloud if it names the plan scene
        that carries it (``forbidden_from``); True when it was filled in. A scene that carries its cloud is kept
        for the plan scenes that will name it; one whose carrier was never heard stays as it came (logged)."""
        if not scene.forbidden_from:
            self._clouds[(scene.session_id, scene.plan_id)] = scene.forbidden
            while len(self._clouds) > topics.PLAN_SCENE_QOS.depth:
                self._clouds.pop(next(iter(self._clouds)))
            return False
        cloud = self._clouds.get((scene.session_id, scene.forbidden_from))
        if cloud is None:
            self.get_logger().error(f"plan {scene.plan_id}: its forbidden cloud is that of plan "
                                    f"{scene.forbidden_from}, which the recorder never heard: recorded without it")
            return False
        scene.forbidden, scene.forbidden_from = cloud, ""
        return True

    def _write(self, plan_id: str, topic: str, data: bytes, stamp_ns: int) -> None:
        try:
            self._plans[plan_id].bag.write(self._bag_names[topic], data, stamp_ns)
        except BagError as error:
            self._close(plan_id, complete=False, message=f"recording stopped: {error}")

    # ------------------------------------------------------------------ opening and closing
    def _on_record(self, request: RecordPlan.Request, response: RecordPlan.Response) -> RecordPlan.Response:
        if request.close:
            if request.plan_id in self._plans:
                self._close(request.plan_id, complete=False, message="")
            response.success = True
            return response
        if request.plan_id in self._plans and str(self._plans[request.plan_id].bag.path) == request.bag_path:
            response.success = True  # the same request again (the planner resends one left unanswered)
            return response
        try:
            self.start(request.plan_id, Path(request.bag_path), handed_scene(request.scene))
            response.success = True
        except (BagError, OSError) as error:
            response.success, response.message = False, str(error)
        return response

    def start(self, plan_id: str, path: Path, scene: dict[str, tuple[bytes, int]] | None = None) -> None:
        """Open the plan's bag and write the scene it uses: ``scene`` (scene topic (relative) -> (exact CDR,
        receive time ns), as the planner received it) or, when None, this recorder's own latched copies. Raises
        BagError if the bag cannot be created."""
        bag = BagWriter(path, limits=self.config.limits())
        try:
            for topic in RECORDED:
                bag.add_topic(self._bag_names[topic.name], topics.type_name(topic),
                              latched=topic.name in _LATCHED_TOPICS)
            bag.set_custom_data("plan_id", plan_id)
        except BagError:
            bag.close()
            raise
        self._plans[plan_id] = _Recording(bag=bag, expander=TrajectoryExpander(PlanTimeline(time.time_ns())),
                                          last_owned=time.monotonic())
        self._subscribe_while_recording()
        self._close_timer.reset()
        for topic, (data, stamp) in sorted(self._scene_of(scene).items(), key=lambda item: item[1][1]):
            if plan_id in self._plans:
                self._write(plan_id, topic, data, stamp)
        if plan_id in self._plans and scene is not None:
            self._plans[plan_id].tumour = scene.get(topics.SCENE_TUMOUR, (None, 0))[0]
            self._plans[plan_id].scene_handed = True
        self.get_logger().info(f"plan {plan_id}: recording to {path}")

    def _scene_of(self, handed: dict[str, tuple[bytes, int]] | None) -> dict[str, tuple[bytes, int]]:
        """What a new bag starts with: the robot description and the scene inputs (``handed`` by the planner, else
        the latched copies this recorder holds), each as (exact CDR, receive time ns), by topic (relative)."""
        kept = {topic: (trim_cdr(data, self._types[topic]), stamp) for topic, (data, stamp) in
                self._last_latched.items() if topic in _SCENE_AND_ROBOT and (handed is None or topic not in _SCENES)}
        return {**kept, **(handed or {})}

    def _close_finished(self) -> None:
        """Close the bags of the plans whose result is in and whose traffic has drained (the timer). Drained: no
        message of the plan for ``quiet_s`` and for several ticks, so a recorder that was not scheduled for a
        while (a loaded machine) takes what is queued for it before it decides."""
        self._ticks += 1
        now = time.monotonic()
        for plan_id, recording in list(self._plans.items()):
            if recording.answered_at is None:
                continue
            quiet = now - recording.last_owned >= self.config.quiet_s and self._ticks - recording.last_owned_tick >= 3
            lacking = recording.lacks()
            if quiet and not lacking:
                self._close(plan_id, complete=True, message="")
            elif quiet and now - recording.answered_at >= self.config.result_wait_s:
                # The worker's latched results come once the recorder has matched it (a worker discovered late)
                self._close(plan_id, complete=False, message=(
                    f"the bag lacks {lacking} {self.config.result_wait_s:g} s after the plan's result"))
            elif now - recording.answered_at >= self.config.max_wait_s:  # still behind: say the bag is cut short
                self._close(plan_id, complete=False, message=(
                    f"recording stopped {self.config.max_wait_s:g} s after the plan's result with its traffic still "
                    "arriving: the bag may lack its last messages"))

    def _close(self, plan_id: str, complete: bool, message: str) -> None:
        """Close the plan's bag, say so, and draw its report (in the background) when the bag is complete."""
        recording = self._plans.pop(plan_id)
        if not self._plans:  # nothing recorded any more: stop receiving the streams and volatile topics
            self._close_timer.cancel()
            for _, subscription in self._recording_subscriptions:
                self.destroy_subscription(subscription)
            self._recording_subscriptions = []
        try:
            recording.bag.close()
        except BagError as error:
            complete, message = False, "; ".join(filter(None, [message, f"closing the bag failed: {error}"]))
        if message:
            self.get_logger().error(f"plan {plan_id}: {message}")
        status = RecordingStatus(plan_id=plan_id, bag_path=str(recording.bag.path), bag_closed=True,
                                 bag_complete=complete, message=message)
        report = self.config.write_report and complete and recording.result is not None and \
            recording.scene is not None and len(recording.result.candidates) > 0
        status.report_closed = not report
        if report:
            status.report_path = str(recording.bag.path) + "_report"
        self._publish(status)
        self.get_logger().info(f"plan {plan_id}: bag closed ({'complete' if complete else 'cut short'})")
        if report:
            thread = threading.Thread(target=self._report, args=(recording, status), name="report", daemon=True)
            self._reports.append(thread)
            thread.start()

    def _publish(self, status: RecordingStatus) -> None:
        if not self.context.ok():  # stopping (SIGINT): the bags are closed, nobody is told any more
            return
        status.header.stamp = self.get_clock().now().to_msg()
        self._status.publish(status)

    def _report(self, recording: _Recording, status: RecordingStatus) -> None:
        """Draw the plan's report from its recorded scene, result and optimum (a thread of its own)."""
        assert recording.scene is not None and recording.result is not None
        scene, settings = plan_scene_to_core(recording.scene)
        scene = replace(scene, name=f"plan {scene.name}", weights=weights_from_msg(recording.scene.weights,
                                                                                   "plan_scene.weights"))
        tumour = recording.tumour or self._last_latched.get(topics.SCENE_TUMOUR, (None, 0))[0]
        if tumour is not None:
            scene = replace(scene, tumour_cloud=cloud_to_array(deserialize_message(tumour, PointCloud2),
                                                               topics.SCENE_TUMOUR).points)
        stamps = sorted(recording.optimum)
        trajectory = Trajectory(times=np.array(stamps, dtype=float) * 1e-9,
                                positions=np.array([recording.optimum[s] for s in stamps], dtype=float))
        error = write_plan_report(recording.result, scene, settings.chain.build(), trajectory if stamps else None,
                                  Path(status.report_path), self.get_logger())
        status.report_closed, status.message = True, error  # (published already: this is the next status)
        if error:
            status.report_path = ""
        self._publish(status)

    def close_all(self) -> None:
        """Close every open bag (a planner stopped mid-plan leaves complete, readable bags) and wait for the
        reports being drawn."""
        for plan_id in list(self._plans):
            self._close(plan_id, complete=False, message="")
        for thread in self._reports:
            thread.join(timeout=30.0)


def handed_scene(inputs: Sequence[SerializedInput]) -> dict[str, tuple[bytes, int]] | None:
    """The scene inputs of a RecordPlan request by topic (relative, whatever namespace they were received in):
    (CDR bytes, receive time ns). None when the request hands none (the recorder's own copies are recorded)."""
    handed = {}
    for item in inputs:
        topic = topics.scene_input_of(item.topic)
        if topic is not None:
            handed[topic] = (bytes(item.data), item.received.sec * 1_000_000_000 + item.received.nanosec)
    return handed if inputs else None


def main(args: list[str] | None = None) -> None:
    spin_node(args, RecorderNode, before_destroy=lambda node: node.close_all())


if __name__ == "__main__":
    main()
