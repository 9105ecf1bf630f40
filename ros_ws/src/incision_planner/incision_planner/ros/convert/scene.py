"""The scene topics -> one core :class:`~...core.model.Scene`.

The planner's defaults (settings, weights, default candidates, path duration: the scene file with the
parameter overrides) come as a base Scene; the messages replace its geometry. The result is checked by
:func:`~...core.scene_checks.validate_scene`, the same rules the offline plan runs, so the same bad scene gives the
same error text from both.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseArray
from incision_msgs_py.msg import RegionNames
from sensor_msgs.msg import PointCloud2

from ...core.model import Candidates, Scene
from ...core.scene import enclosing_sphere
from ...core.scene_checks import validate_scene
from ...core.validation import check_frames, check_same_frame
from .clouds import cloud_to_array
from .fields import read_frame_id
from .poses import pose_array_to_array

__all__ = ["ReceivedScene", "SceneCache", "scene_from_msgs"]


@dataclass(frozen=True)
class ReceivedScene:
    """A scene built from the scene topics, and what converting the messages found.

    Attributes
    ----------
    scene : Scene
        The plan's scene, base frame ``scene.frame_id``, metres: the messages' forbidden cloud, tumour cloud and
        sphere, path (unit, sign-continuous quaternions) and, if a candidate region was given, its points; the
        rest from the base scene.
    notes : tuple of str
        Non-fatal findings for the service response and the log (dropped points, normalised quaternions,
        F_f = 0, F_delta disabled, ...).
    dropped_points : int
        Non-finite points dropped from the forbidden and tumour clouds.
    """

    scene: Scene
    notes: tuple[str, ...] = ()
    dropped_points: int = 0


def scene_from_msgs(
    base: Scene,
    forbidden: PointCloud2,
    tumour: PointCloud2 | None,
    path: PoseArray,
    candidates: PoseArray | None = None,
    region_names: RegionNames | None = None,
    *,
    expected_frame: str | None = None,
    tumour_radius: float = 0.0,
) -> ReceivedScene:
    """Validate and convert the scene messages into one Scene (what the planner does first on a call).

    Parameters
    ----------
    base : Scene
        Settings, weights, candidates and path duration of the plan; its geometry is replaced.
    forbidden : sensor_msgs.msg.PointCloud2
        Forbidden region cloud (error prefix ``"forbidden"``); may be empty (F_f = 0).
    tumour : sensor_msgs.msg.PointCloud2 or None
        Tumour cloud, or None if there is none (error prefix ``"tumour"``); none or empty disables F_delta.
        Otherwise the tumour sphere is the one enclosing it (:func:`~...core.scene.enclosing_sphere`).
    path : geometry_msgs.msg.PoseArray
        Planned path (error prefix ``"path"``).
    candidates : geometry_msgs.msg.PoseArray, optional
        Candidate region: its positions replace the base candidates (error prefix ``"candidates"``).
    region_names : incision_msgs_py.msg.RegionNames, optional
        The names of the forbidden cloud's regions (its ``region`` field; error prefix ``"forbidden_regions"``).
    expected_frame : str, optional
        Frame all topics must be in; see :func:`~...core.validation.check_frames`.
    tumour_radius : float
        rho, metres, instead of the enclosing sphere's radius (0 = the enclosing radius).

    Returns
    -------
    ReceivedScene

    Raises
    ------
    SceneInputError
        The first problem found, naming the field.
    """
    forbidden_arr = cloud_to_array(forbidden, "forbidden")
    tumour_arr = cloud_to_array(tumour, "tumour") if tumour is not None else None
    path_arr = pose_array_to_array(path, "path")
    frames = {"forbidden": forbidden_arr.frame_id, "path": path_arr.frame_id}
    if tumour_arr is not None:
        frames["tumour"] = tumour_arr.frame_id
    if region_names is not None:
        frames["forbidden_regions"] = read_frame_id(region_names, "forbidden_regions")
    names = tuple(str(n) for n in getattr(region_names, "names", ()))
    frame = check_frames(frames, expected_frame)

    tumour_points = tumour_arr.points if tumour_arr is not None else np.zeros((0, 3))
    notes: list[str] = []
    if len(tumour_points):
        centre, radius = enclosing_sphere(tumour_points, notes)  # notes a degenerate cloud
        radius = tumour_radius or radius
    else:
        centre, radius = np.zeros(3), 0.0
    scene = replace(
        base, frame_id=frame, forbidden=forbidden_arr.points, tumour_center=centre, tumour_radius=radius,
        path_poses=path_arr.poses, tumour_cloud=tumour_points, kidney_cloud=np.zeros((0, 3)),
        forbidden_regions=forbidden_arr.regions, region_names=names,
    )

    for name, cloud in (("forbidden", forbidden_arr), ("tumour", tumour_arr)):
        if cloud is not None and cloud.dropped_nonfinite:
            notes.append(f"{name}: dropped {cloud.dropped_nonfinite} non-finite point(s), {len(cloud)} left")
    if candidates is not None:  # before the checks: the placement check measures these candidates
        region = pose_array_to_array(candidates, "candidates", min_poses=1)
        check_same_frame("candidates", region.frame_id, frame)
        scene = scene.with_candidates(Candidates.from_points(region.poses[:, :3]))
    notes += validate_scene(scene)
    if tumour_arr is None:
        notes.append("tumour: no tumour cloud, F_delta disabled")
    elif len(tumour_arr) == 0:
        notes.append("tumour: empty tumour cloud, F_delta disabled")
    if path_arr.normalized:
        notes.append(f"path: normalised {path_arr.normalized} non-unit quaternion(s)")
    dropped = forbidden_arr.dropped_nonfinite + (tumour_arr.dropped_nonfinite if tumour_arr is not None else 0)
    return ReceivedScene(scene, tuple(notes), dropped)


class SceneCache:
    """The last conversion of the scene topics, reused while the messages are the very same objects (nothing was
    published since): the plans of an unchanged scene share its arrays instead of converting a copy each."""

    def __init__(self) -> None:
        self._msgs: tuple[Any, ...] = ()  # held, so their ids stay theirs
        self._received: ReceivedScene | None = None

    def get(self, msgs: Sequence[Any], convert: Callable[[], ReceivedScene]) -> ReceivedScene:
        """``convert()``'s value for these messages (None for an absent one): the last one if they are the same
        objects as last time, else a new conversion (an error is raised, not kept)."""
        key = tuple(msgs)
        same = len(key) == len(self._msgs) and all(a is b for a, b in zip(key, self._msgs, strict=True))
        if self._received is None or not same:
            self._received = None  # a conversion that raises leaves nothing behind
            self._received, self._msgs = convert(), key
        return self._received
