"""The planner's side of the scene hand-over: its scene inputs as received, and the scene status it publishes.

:class:`SceneInputs` keeps each latched scene topic's last message with its exact CDR bytes and arrival time (a
plan's bag records these: ros/plan_outputs.py) and publishes :class:`SceneStatus` (latched,
:data:`.topics.SCENE_STATUS`), which the clients read (:mod:`.scene_status`).
"""

from __future__ import annotations

import array
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from builtin_interfaces.msg import Time
from incision_msgs_py.msg import SceneStatus, SerializedInput
from rclpy.node import Node
from rclpy.serialization import deserialize_message

from ..bag.cdr import exact_cdr
from ..bag.writer import message_type_name
from . import topics
from .scene_status import input_key

__all__ = ["HeldInput", "SceneInputs", "scene_status", "serialized_input"]

#: The scene topics a call needs (the others are optional).
REQUIRED = (topics.SCENE_FORBIDDEN, topics.SCENE_PATH)


@dataclass(frozen=True)
class HeldInput:
    """One scene topic's message as the planner received it: topic as on the graph, the message, its exact CDR
    bytes, and its arrival time (ns since the epoch, system clock)."""

    topic: str
    msg: Any
    data: bytes
    received_ns: int


def _time(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def serialized_input(held: HeldInput) -> SerializedInput:
    """``held`` as the RecordPlan request carries it."""
    return SerializedInput(topic=held.topic, type=message_type_name(held.msg),  # array: no per-byte check
                           data=array.array("B", held.data), received=_time(held.received_ns))


def scene_status(held: Sequence[HeldInput], required: Sequence[str], stamp: Time) -> SceneStatus:
    """The status of the ``held`` scene inputs; ``required``: the topics (as on the graph) a call needs."""
    status = SceneStatus()
    status.header.stamp = stamp
    frames = {h.msg.header.frame_id for h in held}
    status.header.frame_id = frames.pop() if len(frames) == 1 else ""
    for h in held:
        key = input_key(h.msg, h.data)
        status.topics.append(h.topic)
        status.types.append(message_type_name(h.msg))
        status.sizes.append(key.size)
        status.bytes.append(key.length)
        status.stamps.append(h.msg.header.stamp)
        status.frame_ids.append(key.frame_id)
        status.received.append(_time(h.received_ns))
    status.missing = [t for t in required if t not in status.topics]
    status.ready = not status.missing
    return status


class SceneInputs:
    """The planner's scene subscriptions (raw: the exact bytes are kept) and its scene status.

    Parameters
    ----------
    node : the planner.   callback_group : the subscriptions' group.
    """

    def __init__(self, node: Node, callback_group: Any = None) -> None:
        self._node = node
        self._lock = threading.Lock()
        self._held: dict[str, HeldInput] = {}
        self._required = [node.resolve_topic_name(t) for t in REQUIRED]
        self._status = node.create_publisher(SceneStatus, topics.SCENE_STATUS, topics.LATCHED)
        for row in topics.SCENE_INPUTS:
            name = node.resolve_topic_name(row.name)  # held (and named in messages) as on the graph
            node.create_subscription(row.type, row.name, self._receiver(name, row.type), row.qos, raw=True,
                                     callback_group=callback_group)
        self._publish()

    def _receiver(self, topic: str, msg_type: type) -> Any:
        def receive(data: bytes) -> None:
            received_ns = time.time_ns()
            try:
                msg = deserialize_message(bytes(data), msg_type)
                exact = exact_cdr(msg, data)
            except Exception as error:  # a malformed message keeps what was held
                self._node.get_logger().error(f"{topic}: message not readable ({error}): ignored")
                return
            with self._lock:
                self._held[topic] = HeldInput(topic, msg, exact, received_ns)
            self._node.get_logger().info(f"received {topic}")
            self._publish()

        return receive

    def _publish(self) -> None:
        with self._lock:
            held = list(self._held.values())
        if self._node.context.ok():
            self._status.publish(scene_status(held, self._required, self._node.get_clock().now().to_msg()))

    def snapshot(self) -> dict[str, HeldInput]:
        """The scene inputs held now, by topic (as on the graph)."""
        with self._lock:
            return dict(self._held)
