"""Scene publisher: a scene directory on the latched scene topics (the stand-in for a hospital's perception
pipeline, or the output of ``incision_scene build``).

    ros2 run incision_planner scene_publisher --ros-args -p scene:=DIR [-p candidates:=true]

Loads the scene with :func:`~..core.scene.load_scene` (scene.json + arrays, the same reader as ``--scene``),
publishes the forbidden cloud, the tumour cloud, the path and (``candidates``) the candidate region once, with
the latched QoS of the topic table, and keeps the publishers alive so that late subscribers still get them. It
logs once the planner's scene status shows its messages, or (``wait_scene_s``) an error naming what the planner
lacks after that long.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from rclpy.node import Node

from ..bag.cdr import serialize_exact
from ..core.scene import load_scene
from ..planning.parameters import param
from . import topics
from .params import declare_parameters
from .runtime import spin_node
from .scene_bag import scene_messages
from .scene_status import SceneStatusWatch, input_key

QOS = {topic.name: topic.qos for topic in topics.SCENE_INPUTS}


@dataclass(frozen=True)
class ScenePublisherConfig:
    """scene : the scene directory (scene.json).  candidates : also publish its candidates on /scene/candidates."""

    scene: str = param("", "the scene directory (its scene.json) to publish")
    candidates: bool = param(True, "also publish the scene's candidates on /scene/candidates")
    wait_scene_s: float = param(0.0, "log an error when the planner's scene status does not show the scene this long "
                                     "after publishing (0 = never)", "s", low=0.0)

    def __post_init__(self) -> None:
        if not self.scene:
            raise ValueError("scene: give the scene directory (-p scene:=DIR)")


class ScenePublisherNode(Node):
    def __init__(self) -> None:
        super().__init__("scene_publisher")
        config = declare_parameters(self, ScenePublisherConfig)
        scene = load_scene(config.scene)
        self._scene_publishers = []  # kept alive: the latched messages stay available
        self._published = {}
        for name, msg in scene_messages(scene, self.get_clock().now().to_msg(), config.candidates):
            publisher = self.create_publisher(type(msg), name, QOS[name])
            publisher.publish(msg)
            self._scene_publishers.append(publisher)
            self._published[self.resolve_topic_name(name)] = input_key(msg, serialize_exact(msg))
        self._watch, self._wait_s, self._started = SceneStatusWatch(self), config.wait_scene_s, time.monotonic()
        self._confirm = self.create_timer(0.5, self._check_planner)
        self.get_logger().info(f"published scene {scene.name!r} from {config.scene}: {len(scene.forbidden)} forbidden "
                               f"points, {len(scene.path_poses)} poses, {len(scene.candidates)} candidates")


    def _check_planner(self) -> None:
        """Log once whether the planner holds the scene (its scene status), then stop looking."""
        lacking = self._watch.lacks(self._published)
        if not lacking:
            self.get_logger().info("the planner holds the scene")
        elif self._wait_s > 0 and time.monotonic() - self._started >= self._wait_s:
            self.get_logger().error(f"the planner does not hold the scene {self._wait_s:g} s after it was "
                                    f"published: {'; '.join(lacking)}")
        else:
            return
        self._confirm.cancel()


def main(args: list[str] | None = None) -> None:
    spin_node(args, ScenePublisherNode)


if __name__ == "__main__":
    main()
