"""Messages <-> core values: clouds (PointCloud2), poses (PoseArray, Point lists), the scene topics -> a Scene.

The scene rules themselves are in :mod:`...core.validation`; here are the checks particular to a message
(field types, PointCloud2 layout, endianness, quaternion normalisation).
"""

from __future__ import annotations

from .clouds import DATATYPE_NAMES, CloudArray, array_to_cloud, cloud_to_array
from .poses import PathArray, array_to_pose_array, msgs_to_points, pose_array_to_array
from .scene import ReceivedScene, SceneCache, scene_from_msgs

__all__ = [
    "DATATYPE_NAMES",
    "CloudArray",
    "PathArray",
    "ReceivedScene",
    "SceneCache",
    "array_to_cloud",
    "array_to_pose_array",
    "cloud_to_array",
    "msgs_to_points",
    "pose_array_to_array",
    "scene_from_msgs",
]
