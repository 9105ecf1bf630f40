"""RViz / Foxglove markers of the scene and of the optimum's tool trace (the paper's Fig. 3)."""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from ..core.chain import ToolChain
from ..core.linalg import quat_to_matrix

RED = ColorRGBA(r=0.9, g=0.1, b=0.1, a=0.8)
PINK = ColorRGBA(r=1.0, g=0.4, b=0.7, a=0.5)
MAGENTA = ColorRGBA(r=1.0, g=0.0, b=1.0, a=1.0)
GREY = ColorRGBA(r=0.5, g=0.5, b=0.5, a=0.35)
BLUE = ColorRGBA(r=0.1, g=0.3, b=1.0, a=1.0)
BLACK = ColorRGBA(r=0.0, g=0.0, b=0.0, a=1.0)


def _points(array: np.ndarray) -> list[Point]:
    return [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in array]


def _marker(frame_id: str, ns: str, marker_id: int, kind: int, colour: ColorRGBA, scale: float) -> Marker:
    marker = Marker(ns=ns, id=marker_id, type=kind, action=Marker.ADD, color=colour)
    marker.header.frame_id = frame_id
    marker.pose.orientation.w = 1.0
    marker.scale.x = marker.scale.y = marker.scale.z = scale
    return marker


def scene_markers(frame_id: str, forbidden: np.ndarray, tumour_center: np.ndarray, tumour_radius: float,
                  path_poses: np.ndarray, arrows: int = 12, max_points: int = 20_000) -> MarkerArray:
    """Forbidden points (red), tumour sphere (pink), planned path (magenta line) with tip-axis arrows.

    forbidden : (M, 3); tumour_center : (3,); path_poses : (P, 7) x, y, z, qx, qy, qz, qw; base frame.
    A cloud larger than ``max_points`` is shown every k-th point (a display, not the planning data: a marker of
    a million points costs seconds and hundreds of MB to build in Python).
    """
    markers = MarkerArray()
    cloud = _marker(frame_id, "scene/forbidden", 0, Marker.POINTS, RED, 0.0015)
    stride = max(1, -(-len(forbidden) // max_points))
    cloud.points = _points(forbidden[::stride])
    markers.markers.append(cloud)
    if tumour_radius > 0:
        tumour = _marker(frame_id, "scene/tumour", 0, Marker.SPHERE, PINK, 2 * tumour_radius)
        tumour.pose.position = Point(x=float(tumour_center[0]), y=float(tumour_center[1]), z=float(tumour_center[2]))
        markers.markers.append(tumour)
    line = _marker(frame_id, "scene/path", 0, Marker.LINE_STRIP, MAGENTA, 0.0005)
    line.points = _points(path_poses[:, :3])
    markers.markers.append(line)
    for k, index in enumerate(np.linspace(0, len(path_poses) - 1, arrows).astype(int)):
        pose = path_poses[index]
        arrow = _marker(frame_id, "scene/path_axes", k, Marker.ARROW, MAGENTA, 0.0)
        arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.0004, 0.0008, 0.001
        axis = quat_to_matrix(pose[3:] / np.linalg.norm(pose[3:]))[:, 0]  # the last link's axis x_e
        arrow.points = _points(np.array([pose[:3], pose[:3] + 0.006 * axis]))
        markers.markers.append(arrow)
    return markers


def trace_markers(frame_id: str, chain: ToolChain, joint_positions: np.ndarray, incision: np.ndarray,
                  shafts: int = 40) -> MarkerArray:
    """The optimum's tool trace: shaft positions over time (grey lines), tip path (blue), incision (black).

    joint_positions : (K, n + m) the rollout's recorded configurations; incision : (3,), base frame.
    """
    states = [chain.kinematics(q) for q in joint_positions]
    markers = MarkerArray()
    lines = _marker(frame_id, "trace/shaft", 0, Marker.LINE_LIST, GREY, 0.0008)
    for k in np.linspace(0, len(states) - 1, min(shafts, len(states))).astype(int):
        lines.points += _points(np.array([states[k].p_w, states[k].p_s]))
    markers.markers.append(lines)
    tip = _marker(frame_id, "trace/tip", 0, Marker.LINE_STRIP, BLUE, 0.0006)
    tip.points = _points(np.array([s.p_e for s in states]))
    markers.markers.append(tip)
    tool = _marker(frame_id, "trace/tool_final", 0, Marker.LINE_STRIP, BLUE, 0.0015)
    tool.points = _points(np.vstack([states[-1].p_w, states[-1].link_ends]))
    markers.markers.append(tool)
    dot = _marker(frame_id, "trace/incision", 0, Marker.SPHERE, BLACK, 0.004)
    dot.pose.position = Point(x=float(incision[0]), y=float(incision[1]), z=float(incision[2]))
    markers.markers.append(dot)
    return markers

