"""Scene publisher: a scene directory on the latched scene topics (the stand-in for a hospital's perception
pipeline, or the output of ``incision_scene build``).

    ros2 run incision_planner scene_publisher --ros-args -p scene:=DIR [-p candidates:=true]

Loads the scene with :func:`~..core.scene.load_scene` (scene.json + arrays, the same reader as ``--scene``),
publishes the forbidden cloud, the tumour cloud, the path and (``candidates``) the candidate region once, with
the latched QoS of the topic table, and keeps the publishers alive so that late subscribers still get them.
"""

from __future__ import annotations

from dataclasses import dataclass

from rclpy.node import Node

from ..core.scene import load_scene
from ..planning.parameters import param
from . import topics
from .params import declare_parameters
from .runtime import spin_node
from .scene_bag import scene_messages

QOS = {topic.name: topic.qos for topic in topics.SCENE_INPUTS}


@dataclass(frozen=True)
class ScenePublisherConfig:
    """scene : the scene directory (scene.json).  candidates : also publish its candidates on /scene/candidates."""

    scene: str = param("", "the scene directory (its scene.json) to publish")
    candidates: bool = param(True, "also publish the scene's candidates on /scene/candidates")

    def __post_init__(self) -> None:
        if not self.scene:
            raise ValueError("scene: give the scene directory (-p scene:=DIR)")


class ScenePublisherNode(Node):
    def __init__(self) -> None:
        super().__init__("scene_publisher")
        config = declare_parameters(self, ScenePublisherConfig)
        scene = load_scene(config.scene)
        self._scene_publishers = []  # kept alive: the latched messages stay available
        for name, msg in scene_messages(scene, self.get_clock().now().to_msg(), config.candidates):
            publisher = self.create_publisher(type(msg), name, QOS[name])
            publisher.publish(msg)
            self._scene_publishers.append(publisher)
        self.get_logger().info(f"published scene {scene.name!r} from {config.scene}: {len(scene.forbidden)} forbidden "
                               f"points, {len(scene.path_poses)} poses, {len(scene.candidates)} candidates")


def main(args: list[str] | None = None) -> None:
    spin_node(args, ScenePublisherNode)


if __name__ == "__main__":
    main()
