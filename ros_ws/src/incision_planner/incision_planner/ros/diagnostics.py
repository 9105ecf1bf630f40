"""``/diagnostics`` (``diagnostic_msgs/DiagnosticArray``, 1 Hz): the statuses of :mod:`..planning.diagnostics` as
messages, and what the planner reads of itself for them."""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from ..planning.diagnostics import Status, planner_statuses
from . import topics


def diagnostics_msg(statuses: Sequence[Status], stamp: Any) -> DiagnosticArray:
    """The statuses as one DiagnosticArray stamped ``stamp``."""
    msg = DiagnosticArray(status=[
        DiagnosticStatus(level=bytes([s.level]), name=s.name, message=s.message, hardware_id=s.hardware_id,
                         values=[KeyValue(key=k, value=v) for k, v in s.values]) for s in statuses])
    msg.header.stamp = stamp
    return msg


def publish_diagnostics(node: Node, statuses: Callable[[], Sequence[Status]], period_s: float = 1.0) -> None:
    """Publish ``statuses()`` on /diagnostics every ``period_s`` s."""
    publisher = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, topics.HEARTBEAT)
    node.create_timer(period_s, lambda: publisher.publish(diagnostics_msg(statuses(),
                                                                          node.get_clock().now().to_msg())))


def free_bytes(directory: str) -> int | None:
    """Free space (bytes) of the file system of ``directory``, or of its nearest existing parent; None if unknown."""
    path = Path(directory).absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    try:
        return shutil.disk_usage(path).free
    except OSError:
        return None


def planner_health(planner: Any) -> list[Status]:
    """The planner node's statuses (``planner``: a :class:`.planner_node.PlannerNode`)."""
    session, config = planner.session, planner.config
    return planner_statuses(planner.get_fully_qualified_name(), session.slots.running, session.slots.waiting,
                            session.slots.size, planner.outputs.recorder.running(),
                            free_bytes(config.bag_dir), config.min_free_bytes,
                            session.heartbeat_ages(time.monotonic()), config.worker_timeout_s)
