"""What a replay of a bag offers and when, without ROS: the QoS of each topic and the playback timeline.

The node that publishes a bag is :mod:`incision_planner.ros.replay_node` (the ``replay`` executable).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import replace

from .qos import QosSpec
from .reader import read_bag
from .writer import TopicRecord


def replay_qos(topic: TopicRecord) -> QosSpec:
    """The QoS to offer when replaying ``topic``.

    Its first recorded profile (rosbag2's choice when all publishers offered the same durability), reliable +
    volatile depth 10 when none was recorded or the durabilities differ. A recorded depth of 0 (unknown) becomes
    1 for a latched topic and 10 otherwise.
    """
    spec = topic.qos[0] if topic.qos else QosSpec.volatile()
    if topic.qos and not all(q.durability == spec.durability for q in topic.qos):
        spec = QosSpec.volatile()
    if spec.history != "keep_all" and spec.depth == 0:
        spec = replace(spec, depth=1 if spec.is_latched else 10)
    return spec


def timeline(path: str | os.PathLike[str], topics: Iterable[str] | None = None,
             rate: float = 1.0) -> Iterator[tuple[float, str, bytes]]:
    """The bag's messages in log-time order as ``(t, topic, data)``.

    Parameters
    ----------
    path, topics
        The bag and the topics to play, as for :func:`~.reader.read_bag`.
    rate : float
        Playback rate factor (> 0).

    Yields
    ------
    t : float
        When to publish, seconds after the first message: the recorded log-time offset divided by ``rate``.
    topic : str
    data : bytes
        The recorded CDR bytes.

    Raises
    ------
    BagError
        As :func:`~.reader.read_bag`.
    """
    first_ns: int | None = None
    for topic, _type_name, log_time_ns, data in read_bag(path, topics):
        if first_ns is None:
            first_ns = log_time_ns
        yield (log_time_ns - first_ns) / 1e9 / rate, topic, data
