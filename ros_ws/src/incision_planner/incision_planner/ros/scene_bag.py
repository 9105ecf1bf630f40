"""A scene's topic messages (the latched scene inputs of :mod:`.topics`), published by the scene publisher node
and written as a scene bag (``scripts/make_scene_bag.py``, ``incision_scene build``)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from builtin_interfaces.msg import Time
from incision_msgs_py.msg import RegionNames

from ..bag.writer import BagWriter
from ..core.model import Scene
from . import topics
from .convert import array_to_cloud, array_to_pose_array
from .messages import region_field

__all__ = ["scene_messages", "write_scene_bag"]

# A fixed recording time, so a scene bag is byte-for-byte reproducible.
START_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z


def scene_messages(scene: Scene, stamp: Time, candidates: bool = False) -> list[tuple[str, object]]:
    """(topic (relative), message) of the forbidden cloud (with its ``region`` field when the scene has region
    indices), the tumour cloud, the path, the region names (when the scene has regions or names) and, if
    ``candidates``, the candidate region (positions, identity orientations). Clouds are float64 so the planner sees
    exactly the scene's numbers (float32 would round them by ~1e-8 m)."""
    forbidden = array_to_cloud(scene.forbidden, scene.frame_id, stamp, dtype=np.float64,
                               extra_fields=region_field(scene.forbidden, scene.forbidden_regions))
    messages: list[tuple[str, object]] = [
        (topics.SCENE_FORBIDDEN, forbidden),
        (topics.SCENE_TUMOUR, array_to_cloud(scene.tumour_cloud, scene.frame_id, stamp, dtype=np.float64)),
        (topics.SCENE_PATH, array_to_pose_array(scene.path_poses, scene.frame_id, stamp)),
    ]
    if len(scene.forbidden_regions) or scene.region_names:
        names = RegionNames(names=list(scene.region_names))
        names.header.frame_id, names.header.stamp = scene.frame_id, stamp
        messages.append((topics.SCENE_FORBIDDEN_REGIONS, names))
    if candidates:
        points = np.asarray(scene.candidates.points, dtype=float)
        poses = np.hstack([points, np.tile([0.0, 0.0, 0.0, 1.0], (len(points), 1))])
        messages.append((topics.SCENE_CANDIDATES, array_to_pose_array(poses, scene.frame_id, stamp)))
    return messages


def write_scene_bag(out: Path, scene: Scene, description: str, candidates: bool = False) -> list[str]:
    """Write the scene's messages (:func:`scene_messages`) to a new MCAP bag ``out`` (replaced if it exists), under
    their names in the root namespace (``/scene/forbidden``: ``replay`` plays them into any namespace); returns the
    topics written."""
    if out.exists():
        shutil.rmtree(out)
    stamp = Time(sec=START_NS // 1_000_000_000, nanosec=0)
    messages = [(topics.qualified(name), msg) for name, msg in scene_messages(scene, stamp, candidates)]
    with BagWriter(out) as bag:
        bag.set_custom_data("scene", description)
        for offset, (topic, msg) in enumerate(messages):
            bag.add_topic(topic, f"{type(msg).__module__.split('.')[0]}/msg/{type(msg).__name__}", latched=True)
            bag.write_message(topic, msg, START_NS + offset * 1_000_000)
    return [topic for topic, _ in messages]
