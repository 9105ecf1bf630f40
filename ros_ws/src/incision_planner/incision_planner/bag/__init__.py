"""MCAP recording in the rosbag2 (Jazzy) layout, a library: write, read, inspect, repair bags, plan a replay.

The writer and reader need no ROS installation (only ``mcap`` and ``pyyaml``); serializing rclpy messages
(:mod:`.cdr`) and deserializing them use rclpy's serialization and the message packages: take those parts
out of their own modules; this package namespace re-exports the ROS-free API only. Nothing here is a node or imports
``ros``/``apps``: the replay node is :mod:`incision_planner.ros.replay_node`, re-scoring a bag is
:mod:`incision_planner.apps.rescore`.
"""

from __future__ import annotations

from .errors import BagError, BagLimitError, CdrError, TypeNotFoundError
from .qos import QosSpec
from .reader import BagInfo, BagMessage, RecoveryReport, bag_info, read_bag, recover
from .schema import MessageSchema, message_schema
from .writer import BagLimits, BagWriter, TopicRecord

__all__ = [
    "BagError",
    "BagInfo",
    "BagLimitError",
    "BagLimits",
    "BagMessage",
    "BagWriter",
    "CdrError",
    "MessageSchema",
    "QosSpec",
    "RecoveryReport",
    "TopicRecord",
    "TypeNotFoundError",
    "bag_info",
    "message_schema",
    "read_bag",
    "recover",
]
