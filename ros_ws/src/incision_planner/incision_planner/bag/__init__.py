"""MCAP recording in the rosbag2 (Jazzy) layout: write, read, inspect, repair and replay bags.

The writer and reader need no ROS installation (only ``mcap`` and ``pyyaml``); serializing rclpy messages
(:mod:`.cdr`), deserializing and :mod:`.replay` use rclpy. Import the ROS-dependent parts from their
modules; this package namespace re-exports the ROS-free API only.
"""

from __future__ import annotations

from .errors import BagError, CdrError, TypeNotFoundError
from .qos import QosSpec
from .reader import BagInfo, BagMessage, RecoveryReport, bag_info, read_bag, recover
from .schema import MessageSchema, message_schema
from .writer import BagWriter, TopicRecord

__all__ = [
    "BagError",
    "BagInfo",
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
