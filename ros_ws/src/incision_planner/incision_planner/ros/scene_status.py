"""The clients' side of the scene hand-over: the planner's scene status (incision_msgs_py/SceneStatus, latched on
:data:`.topics.SCENE_STATUS`) as replay, scene_publisher and plan_client read it: :meth:`SceneStatusWatch.lacks`
names what the planner does not hold of a published scene (or of the required topics).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

from incision_msgs_py.msg import SceneStatus
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2

from . import topics

__all__ = ["InputKey", "SceneStatusWatch", "input_key", "input_size"]


class InputKey(NamedTuple):
    """What identifies a scene message in a status: size (points or poses), CDR length (bytes), header stamp
    (ns since the epoch) and frame."""

    size: int
    length: int
    stamp_ns: int
    frame_id: str


def _ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def input_size(msg: Any) -> int:
    """A scene message's size: the points of a cloud (width x height), else the length of its first list (the
    poses of a pose array, the names of a list of names); 0 without one."""
    if isinstance(msg, PointCloud2):
        return int(msg.width * msg.height)
    for name, kind in msg.get_fields_and_field_types().items():
        if kind.startswith("sequence<"):
            return len(getattr(msg, name))
    return 0


def input_key(msg: Any, data: bytes) -> InputKey:
    """The key of scene message ``msg`` (any scene input: it has a header) whose exact CDR is ``data``."""
    return InputKey(input_size(msg), len(data), _ns(msg.header.stamp), msg.header.frame_id)


class SceneStatusWatch:
    """A client's view of the planner's scene status (the latest message, in ``node``'s namespace)."""

    def __init__(self, node: Node) -> None:
        self.status: SceneStatus | None = None
        node.create_subscription(SceneStatus, topics.SCENE_STATUS, self._on_status, topics.LATCHED)
        self._name = node.resolve_topic_name(topics.SCENE_STATUS)

    def _on_status(self, msg: SceneStatus) -> None:
        self.status = msg

    def lacks(self, expected: Mapping[str, InputKey] | None = None) -> list[str]:
        """What the planner does not hold: of ``expected`` (topic as on the graph -> the key of what was
        published), each topic absent or holding another message; with None, the required topics it lacks.
        Empty once it holds them."""
        status = self.status
        if status is None:
            return [f"no scene status on {self._name} yet (is the planner running, in this namespace and domain?)"]
        if expected is None:
            return [f"{t} (not received)" for t in status.missing]
        held = {t: InputKey(int(status.sizes[k]), int(status.bytes[k]), _ns(status.stamps[k]), status.frame_ids[k])
                for k, t in enumerate(status.topics)}
        lacking = []
        for topic, key in sorted(expected.items()):
            got = held.get(topic)
            if got is None:
                lacking.append(f"{topic} (not received)")
            elif got != key:
                lacking.append(f"{topic} (holds another message: {got.size} items, {got.length} bytes, stamp "
                               f"{got.stamp_ns} ns, frame {got.frame_id!r}; published {key.size}, {key.length}, "
                               f"{key.stamp_ns}, {key.frame_id!r})")
        return lacking
