"""Records a plan's traffic to an MCAP bag (rosbag2 layout) from inside the planner node.

Raw subscriptions to every topic of the graph deliver the serialized messages as they travelled; while a plan
is being recorded they are written to its bag (trimmed to their exact CDR length, which independent readers
such as rosbags require). The latest message of each latched scene topic is kept, so a bag starts with the
scene its plan used. A failing bag (unwritable directory, full disk) is reported and the plan goes on.

The recorder is a node of its own with a single-threaded executor on its own thread: a plan's JointState
stream is tens of thousands of messages, which rclpy's multi-threaded executor dispatches about 8x slower
(measured here: 1.2k vs 10k messages/s). The JointState streams are subscribed only while a bag is open (the
workers keep a transient-local history, so nothing published just before is lost), and every message that
names its plan (``plan_id``, or a JointState's ``<plan_id>/...`` frame) goes only to that plan's bag.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message

from ..bag.cdr import exact_cdr, trim_cdr
from ..bag.errors import BagError
from ..bag.writer import UNBOUNDED, BagLimits, BagWriter, message_type_name
from . import topics

# Everything a plan's bag holds: the topic table.
RECORDED = topics.TOPICS
# High-rate streams: subscribed only while a plan is being recorded.
_STREAMS = {t.name for t in RECORDED if t.stream}
# State topics (latched, depth 1) as opposed to the worker streams that only keep a history for late readers.
_LATCHED_TOPICS = {t.name for t in RECORDED if t.qos.durability == topics.LATCHED.durability and t.qos.depth <= 16}
_SCENE_AND_ROBOT = {t.name for t in topics.SCENE_INPUTS} | {topics.ROBOT_DESCRIPTION}  # a bag starts with them


class PlanRecorder:
    """A recorder node (raw subscriptions) feeding the bags of the plans being recorded.

    Parameters
    ----------
    name : node name.  context : the rclpy context (the planner's).
    on_error : called with a message when a bag fails (the recording of that plan stops, nothing else).
    limits : every bag's disk bounds (reaching one stops that plan's recording; its bag is closed complete).
    """

    def __init__(self, name: str, context: Context | None, on_error: Callable[[str, str], None],
                 limits: BagLimits = UNBOUNDED) -> None:
        node = Node(name, context=context)
        self._node = node
        self._on_error = on_error
        self._limits = limits
        self._lock = threading.Lock()
        self._bags: dict[str, BagWriter] = {}
        self._last_latched: dict[str, tuple[bytes, int]] = {}
        self._types = {t.name: t.type for t in RECORDED}
        self._last_write = time.monotonic()
        self._last_owned: dict[str, float] = {}  # per recorded plan: when a message naming it last arrived
        self._answered: set[str] = set()  # recorded plans whose PlanResult has been written
        self._qos = {t.name: t.qos for t in RECORDED}
        self._stream_subscriptions: list[Any] = []
        for topic in RECORDED:
            if not topic.stream:
                self._subscribe(topic.name, topic.type)
        self._executor = SingleThreadedExecutor(context=context)
        self._executor.add_node(node)
        self._thread = threading.Thread(target=self._spin, name="recorder", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self._executor.spin()
        except ExternalShutdownException:
            pass

    def _subscribe(self, name: str, msg_type: type) -> Any:
        qos = self._qos[name]
        # A deep reader queue: the recorder must not lose messages while it is behind (latched topics have
        # writer depth 1, but a burst of markers must still be recorded one by one).
        deep = QoSProfile(history=qos.history, depth=max(qos.depth, 5000), reliability=qos.reliability,
                          durability=qos.durability)
        return self._node.create_subscription(msg_type, name, self._callback(name), deep, raw=True)

    def _callback(self, topic: str) -> Callable[[bytes], None]:
        def receive(data: bytes) -> None:
            self._receive(topic, data)

        return receive

    def _receive(self, topic: str, data: bytes) -> None:
        now = time.time_ns()
        with self._lock:
            if topic in _LATCHED_TOPICS:
                self._last_latched[topic] = (bytes(data), now)
            bags = list(self._bags.items())
        if not bags:
            return
        msg = deserialize_message(bytes(data), self._types[topic])
        exact = exact_cdr(msg, data)
        owner = getattr(msg, "plan_id", None)
        if owner is None and topic in _STREAMS:
            owner = msg.header.frame_id.split("/", 1)[0]
        for plan_id, bag in bags:
            if not owner or owner == plan_id:
                self._write(plan_id, bag, topic, exact, now)
        if topic != topics.WORKER_STATUS:  # heartbeats never stop: they do not count as plan traffic
            self._last_write = time.monotonic()
            if owner and any(owner == plan_id for plan_id, _ in bags):
                self._last_owned[owner] = self._last_write
                if topic == topics.PLAN_RESULT:
                    self._answered.add(owner)

    def _write(self, plan_id: str, bag: BagWriter, topic: str, data: bytes, stamp_ns: int) -> None:
        try:
            bag.write(topic, data, stamp_ns)
        except BagError as error:
            with self._lock:
                self._bags.pop(plan_id, None)
            self._on_error(plan_id, f"recording stopped: {error}")
            try:
                bag.close()
            except BagError:
                pass

    def start(self, plan_id: str, path: Path) -> None:
        """Open the plan's bag and write the scene it uses. Raises BagError if the bag cannot be created."""
        bag = BagWriter(path, limits=self._limits)
        try:
            for topic in RECORDED:
                bag.add_topic(topic.name, message_type_name(topic.type), latched=topic.name in _LATCHED_TOPICS)
            bag.set_custom_data("plan_id", plan_id)
        except BagError:
            bag.close()
            raise
        with self._lock:
            latched = dict(self._last_latched)
            self._bags[plan_id] = bag
            if not self._stream_subscriptions:
                self._stream_subscriptions = [self._subscribe(t.name, t.type) for t in RECORDED if t.stream]
        for topic, (data, stamp) in sorted(latched.items(), key=lambda item: item[1][1]):
            if topic in _SCENE_AND_ROBOT:
                self._write(plan_id, bag, topic, trim_cdr(data, self._types[topic]), stamp)

    def stop(self, plan_id: str, quiet_s: float = 0.5, max_wait_s: float = 120.0) -> Any:
        """Close the plan's bag once no message of this plan has arrived for ``quiet_s`` (the recorder may be
        behind the graph: the last joint states can still be queued when the plan completes); returns its path.
        The wait is bounded (``max_wait_s``) but generous: the recorder writes ~1-3k messages/s, so a 5000-step
        plan's ~28k JointStates can take tens of seconds to drain, and a bag cut short would lose them.
        Only the plan's own traffic counts, so other plans running meanwhile do not hold its bag open. With
        ``quiet_s > 0`` it first waits for the plan's own PlanResult (published just before this call), which
        ends the plan's traffic: a plan whose last other message is older than ``quiet_s`` is not cut short."""
        deadline = time.monotonic() + max_wait_s
        while quiet_s > 0 and time.monotonic() < deadline and plan_id not in self._answered:
            time.sleep(0.02)
        while time.monotonic() < deadline and time.monotonic() - self._last_owned.get(
                plan_id, self._last_write) < quiet_s:
            time.sleep(0.05)
        streams: list[Any] = []
        with self._lock:
            self._last_owned.pop(plan_id, None)
            self._answered.discard(plan_id)
            bag = self._bags.pop(plan_id, None)
            if not self._bags:  # nothing recorded any more: stop receiving the high-rate streams
                streams, self._stream_subscriptions = self._stream_subscriptions, []
        for subscription in streams:
            self._node.destroy_subscription(subscription)
        if bag is None:
            return None
        try:
            bag.close()
        except BagError as error:
            self._on_error(plan_id, f"closing the bag failed: {error}")
        return bag.path

    def close_all(self) -> None:
        """Close every open bag (a planner stopped mid-plan leaves complete, readable bags) and the node."""
        with self._lock:
            bags = list(self._bags.values())
            self._bags.clear()
        for bag in bags:
            try:
                bag.close()
            except BagError:
                pass
        self._executor.shutdown(timeout_sec=1.0)
        self._thread.join(timeout=2.0)  # its spin has returned (the context is shut down): nothing uses the node
        self._node.destroy_node()
