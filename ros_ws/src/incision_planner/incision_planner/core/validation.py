"""The array rules of a scene, for the offline plan and the service alike, and :class:`SceneInputError`.

A bad input raises :class:`SceneInputError`, whose ``str()`` names the field path and the reason, e.g.
``path.poses[5].orientation: zero quaternion (norm 0), not a rotation`` or ``tumour: need at least 4 points
(T, 3) to fit a sphere, got (3, 3)``: the same text for the same bad scene, from a scene directory or the
scene topics. The rules of a whole scene are in :mod:`.scene_checks`; the candidate and grid rules run when a
:class:`~.model.Candidates` / :class:`~.model.CandidateGrid` is built. Message layouts are checked in
``ros/convert``. Arrays in the base frame, metres; poses ``x, y, z, qx, qy, qz, qw``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "MIN_PATH_POSES",
    "MIN_TUMOUR_POINTS",
    "MIN_TUMOUR_RADIUS",
    "POSE_COMPONENTS",
    "SceneInputError",
    "check_body_mesh",
    "check_candidate_points",
    "check_finite",
    "check_frames",
    "check_points",
    "check_pose_count",
    "check_poses",
    "check_quaternions",
    "check_same_frame",
    "check_tumour",
    "check_tumour_points",
    "quaternion_norms",
]


class SceneInputError(ValueError):
    """Invalid scene input.

    ``str()`` is ``"<field>: <reason>"``, e.g.
    ``"forbidden.fields: no 'z' field (have: x, y, intensity)"``.

    Attributes
    ----------
    field : str
        Path of the offending field, e.g. ``"forbidden.point_step"`` or ``"path.poses[3].orientation"``.
    reason : str
        What is wrong with it.
    """

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


# --------------------------------------------------------------------------------------------------
# point and pose arrays
# --------------------------------------------------------------------------------------------------

#: Names of the seven components of a pose row, as the fields of ``geometry_msgs/Pose``.
POSE_COMPONENTS: tuple[str, ...] = (
    *(f"position.{c}" for c in "xyz"),
    *(f"orientation.{c}" for c in "xyzw"),
)
#: Fewest poses of a path (a spline needs two).
MIN_PATH_POSES = 2
#: A quaternion of smaller norm is no rotation.
_ZERO_QUATERNION_NORM = 1e-9


def check_finite(values: NDArray[np.float64], field: str, components: Sequence[str]) -> None:
    """Reject the first non-finite value of a (N, C) array, naming its row and component.

    Parameters
    ----------
    values : array, shape (N, C)
        E.g. points (C = 3) or poses (C = 7).
    field : str
        Path of the array, e.g. ``"path.poses"`` or ``"request.candidates"``.
    components : sequence of str, length C
        Names of the columns, e.g. ``"xyz"`` or :data:`POSE_COMPONENTS`.

    Raises
    ------
    SceneInputError
        ``"<field>[i].<component>: non-finite value (nan)"``.
    """
    bad = ~np.isfinite(values)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise SceneInputError(f"{field}[{i}].{components[j]}", f"non-finite value ({values[i, j]})")


def check_points(points: ArrayLike, field: str) -> NDArray[np.float64]:
    """A finite (N, 3) point array (N may be 0).

    Parameters
    ----------
    points : array_like, shape (N, 3)
        Points in the scene's frame, metres.
    field : str
        Path of the array, e.g. ``"forbidden"``.

    Returns
    -------
    array, shape (N, 3), float64

    Raises
    ------
    SceneInputError
        ``"<field>: shape (...), expected (N, 3)"`` or ``"<field>[i].y: non-finite value (nan)"``.
    """
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise SceneInputError(field, f"shape {arr.shape}, expected (N, 3)")
    check_finite(arr, field, "xyz")
    return arr


def check_pose_count(count: int, field: str, min_poses: int = MIN_PATH_POSES) -> None:
    """Reject fewer than ``min_poses`` poses.

    Raises
    ------
    SceneInputError
        ``"<field>: empty, a path needs at least 2 poses"`` or ``"<field>: only 1 pose, a path needs at least 2"``.
    """
    if count == 0:
        raise SceneInputError(field, f"empty, a path needs at least {min_poses} poses")
    if count < min_poses:
        raise SceneInputError(field, f"only {count} pose{'s' if count != 1 else ''}, a path needs at least {min_poses}")


def quaternion_norms(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row norms of (P, 4) quaternions without overflow for huge components (|q_i| > 1e154); shape (P,)."""
    with np.errstate(over="ignore", under="ignore"):
        norms = np.linalg.norm(q, axis=1)
    bad = ~np.isfinite(norms) | (norms < 1e-150)  # overflow or underflow of the squares: rescale
    if bad.any():
        scale = np.abs(q[bad]).max(axis=1)
        safe = np.where(scale > 0.0, scale, 1.0)
        norms[bad] = scale * np.linalg.norm(q[bad] / safe[:, None], axis=1)
    return norms


def check_quaternions(q: NDArray[np.float64], field: str) -> NDArray[np.float64]:
    """Reject zero quaternions (norm < 1e-9); return the norms.

    Parameters
    ----------
    q : array, shape (P, 4)
        ``qx, qy, qz, qw`` of each pose, finite, not necessarily unit.
    field : str
        Path of the pose array, e.g. ``"path.poses"``.

    Returns
    -------
    array, shape (P,)
        The norms, all >= 1e-9.

    Raises
    ------
    SceneInputError
        ``"<field>[i].orientation: zero quaternion (norm 0), not a rotation"`` for the first such pose i.
    """
    norms = quaternion_norms(q)
    zero = norms < _ZERO_QUATERNION_NORM
    if zero.any():
        i = int(np.flatnonzero(zero)[0])
        raise SceneInputError(f"{field}[{i}].orientation", f"zero quaternion (norm {norms[i]:.3g}), not a rotation")
    return norms


def check_poses(poses: ArrayLike, field: str = "path", *, min_poses: int = MIN_PATH_POSES) -> NDArray[np.float64]:
    """A path of at least ``min_poses`` finite poses with non-zero quaternions.

    Parameters
    ----------
    poses : array_like, shape (P, 7)
        ``x, y, z, qx, qy, qz, qw`` in the scene's frame (quaternions need not be unit).
    field : str
        Path of the path, e.g. ``"path"``; the poses are ``<field>.poses``.
    min_poses : int
        Fewest poses accepted.

    Returns
    -------
    array, shape (P, 7), float64

    Raises
    ------
    SceneInputError
        Wrong shape, too few poses, a non-finite value (``path.poses[i].position.x``), a zero quaternion
        (``path.poses[i].orientation``).
    """
    f = f"{field}.poses"
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 7:
        raise SceneInputError(f, f"shape {arr.shape}, expected (P, 7)")
    check_pose_count(arr.shape[0], f, min_poses)
    check_finite(arr, f, POSE_COMPONENTS)
    check_quaternions(arr[:, 3:], f)
    return arr


# --------------------------------------------------------------------------------------------------
# frames
# --------------------------------------------------------------------------------------------------


def check_frames(frames: Mapping[str, str], expected: str | None = None) -> str:
    """Check that the scene's parts share one frame.

    Parameters
    ----------
    frames : mapping of str to str
        Part (field) name -> its frame id, e.g. ``{"forbidden": "base", "path": "base"}``.
        Empty frame ids ("unset") are ignored.
    expected : str, optional
        The frame they must be in (e.g. the robot base frame parameter).

    Returns
    -------
    str
        The common frame: the first non-empty one, else ``expected``, else "".

    Raises
    ------
    SceneInputError
        E.g. ``"tumour.header.frame_id: 'camera' differs from forbidden.header.frame_id 'base'"``.
    """
    ref_name: str | None = None
    ref_frame = expected or ""
    for name, frame in frames.items():
        if not isinstance(frame, str):
            raise SceneInputError(f"{name}.header.frame_id", f"not a string ({type(frame).__name__})")
        if not frame:
            continue
        if expected:
            if frame != expected:
                raise SceneInputError(
                    f"{name}.header.frame_id", f"{frame!r} differs from the expected frame {expected!r}"
                )
        elif ref_name is None:
            ref_name, ref_frame = name, frame
        elif frame != ref_frame:
            raise SceneInputError(
                f"{name}.header.frame_id", f"{frame!r} differs from {ref_name}.header.frame_id {ref_frame!r}"
            )
    return ref_frame


def check_same_frame(name: str, frame: str, scene_frame: str) -> None:
    """One more part of a scene (e.g. the candidate region) must be in the scene's frame ("" = unset, accepted).

    Raises
    ------
    SceneInputError
        ``"candidates.header.frame_id: 'camera' differs from the scene frame 'base_link'"``.
    """
    if frame and frame != scene_frame:
        raise SceneInputError(f"{name}.header.frame_id", f"{frame!r} differs from the scene frame {scene_frame!r}")


# --------------------------------------------------------------------------------------------------
# candidates and grids
# --------------------------------------------------------------------------------------------------


def check_candidate_points(points: NDArray[np.float64], indices: NDArray[np.int64]) -> None:
    """Candidate incision points: at least one, finite, one grid index [i, j] (or [-1, -1]) each.

    Parameters
    ----------
    points : array, shape (K, 3)
        Base frame, metres.
    indices : array, shape (K, 2)
        Grid index of each point, -1 when it is not on a grid.

    Raises
    ------
    SceneInputError
        ``"candidates: expected shape (K >= 1, 3), got (...)"``, ``"candidates: non-finite coordinates"``,
        ``"candidates.indices: expected one [i, j] per point"``.
    """
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise SceneInputError("candidates", f"expected shape (K >= 1, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise SceneInputError("candidates", "non-finite coordinates")
    if indices.shape != (len(points), 2):
        raise SceneInputError("candidates.indices", "expected one [i, j] per point")


# --------------------------------------------------------------------------------------------------
# the tumour
# --------------------------------------------------------------------------------------------------

#: Fewest points a sphere is fitted to (4 unknowns: the centre and |c|^2 - r^2).
MIN_TUMOUR_POINTS = 4
#: m; the smallest tumour sphere fitted to a cloud (coincident points would give rho = 0, which disables F_delta).
MIN_TUMOUR_RADIUS = 1e-3


def check_tumour_points(points: NDArray[np.float64]) -> None:
    """The tumour cloud a sphere is fitted to: shape (T, 3), T >= 4.

    Raises
    ------
    SceneInputError
        ``"tumour: need at least 4 points (T, 3) to fit a sphere, got (3, 3)"``.
    """
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < MIN_TUMOUR_POINTS:
        raise SceneInputError(
            "tumour", f"need at least {MIN_TUMOUR_POINTS} points (T, 3) to fit a sphere, got {points.shape}"
        )


def check_tumour(centre: ArrayLike, radius: float) -> None:
    """The tumour sphere: a finite centre (3,) and a finite radius rho, metres (rho <= 0 disables F_delta).

    Raises
    ------
    SceneInputError
        ``"tumour: its enclosing sphere is not finite (centre [...], radius ...): coordinates out of range"``.
    """
    c = np.asarray(centre, dtype=np.float64)
    if c.shape != (3,):
        raise SceneInputError("tumour", f"centre of shape {c.shape}, expected (3,)")
    if not (np.all(np.isfinite(c)) and math.isfinite(radius)):
        raise SceneInputError(
            "tumour", f"its enclosing sphere is not finite (centre {c.tolist()}, radius {radius}): "
            "coordinates out of range"
        )


# --------------------------------------------------------------------------------------------------
# the whole scene
# --------------------------------------------------------------------------------------------------


# Largest extent (m) a body mesh in the robot base frame can plausibly have: a mesh in millimetres is 1000x.
MAX_BODY_EXTENT_M = 5.0


def check_body_mesh(vertices: ArrayLike, faces: ArrayLike, field: str = "body_mesh") -> None:
    """A triangle mesh of the patient's body: vertices (V, 3) finite, base frame, metres; faces (F, 3) indices.

    An empty mesh (V = 0 and F = 0) is no body. Raises :class:`SceneInputError` naming ``field``: a shape that
    is not (N, 3), a non-finite vertex, a face index outside the vertices, vertices without faces, or an extent
    beyond :data:`MAX_BODY_EXTENT_M` (a mesh in millimetres: convert it to metres).
    """
    v = check_points(vertices, f"{field}.vertices")
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or (len(f) and not np.issubdtype(f.dtype, np.integer)):
        raise SceneInputError(f"{field}.faces", f"shape {f.shape} of {f.dtype}, expected (F, 3) integers")
    if len(v) and not len(f):
        raise SceneInputError(f"{field}.faces", f"{len(v)} vertices but no triangles")
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise SceneInputError(f"{field}.faces", f"vertex index {int(f.max())} outside the {len(v)} vertices")
    if len(v):
        extent = float(np.max(v.max(axis=0) - v.min(axis=0)))
        if extent > MAX_BODY_EXTENT_M:
            raise SceneInputError(field, f"{extent:.4g} m across (max {MAX_BODY_EXTENT_M} m): in millimetres? "
                                         "the body mesh must be in metres, robot base frame")


