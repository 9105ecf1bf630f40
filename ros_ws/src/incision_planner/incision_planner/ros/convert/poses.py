"""``geometry_msgs/PoseArray`` <-> (P, 7) pose arrays, and ``geometry_msgs/Point`` lists -> (K, 3) arrays.

A problem raises :class:`~...core.validation.SceneInputError` naming the field, e.g.
``path.poses[3].orientation: zero quaternion (norm 0), not a rotation``. Non-unit quaternions are not errors:
they are normalised and counted (:attr:`PathArray.normalized`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseArray
from numpy.typing import ArrayLike, NDArray

from ...core.validation import (
    POSE_COMPONENTS,
    SceneInputError,
    check_finite,
    check_pose_count,
    check_quaternions,
    quaternion_norms,
)
from .fields import is_real, make_header, read_frame_id

__all__ = ["PathArray", "array_to_pose_array", "msgs_to_points", "pose_array_to_array"]

#: A quaternion whose norm differs from 1 by more than this is counted as normalised.
_UNIT_TOL = 1e-6


@dataclass(frozen=True)
class PathArray:
    """A validated oriented path.

    Attributes
    ----------
    poses : array, shape (P, 7), float64
        Tool-tip poses ``x, y, z, qx, qy, qz, qw`` in frame ``frame_id``. Quaternions are unit and
        sign-continuous (``dot(q[i], q[i+1]) >= 0``; q and -q are the same rotation, so any pose
        whose quaternion pointed the other way was flipped; the first pose keeps its sign).
    frame_id : str
        ``header.frame_id`` of the message ("" if unset).
    normalized : int
        How many quaternions were not unit (``|1 - |q|| > 1e-6``) and got normalised.
    """

    poses: NDArray[np.float64]
    frame_id: str
    normalized: int = 0

    def __len__(self) -> int:
        return int(self.poses.shape[0])

    @property
    def positions(self) -> NDArray[np.float64]:
        """Shape (P, 3), frame ``frame_id``."""
        return self.poses[:, :3]

    @property
    def quaternions(self) -> NDArray[np.float64]:
        """Shape (P, 4), ``qx, qy, qz, qw``."""
        return self.poses[:, 3:]


def pose_array_to_array(msg: PoseArray, field_name: str = "path", *, min_poses: int = 2) -> PathArray:
    """Read a ``geometry_msgs/PoseArray`` into a validated (P, 7) array.

    Parameters
    ----------
    msg : geometry_msgs.msg.PoseArray
        The planned tool-tip path, poses in frame ``msg.header.frame_id``.
    field_name : str
        Prefix of error field paths.
    min_poses : int
        Fewest poses accepted (a path needs at least two).

    Returns
    -------
    PathArray
        ``poses`` shape (P, 7) ``x, y, z, qx, qy, qz, qw``; quaternions normalised and
        sign-continuous.

    Raises
    ------
    SceneInputError
        Not a PoseArray; fewer than ``min_poses`` poses; a non-numeric or non-finite value
        (naming the pose index); a zero quaternion (norm < 1e-9, naming the pose index).
    """
    f = field_name
    if msg is None or not hasattr(msg, "poses"):
        raise SceneInputError(f, f"expected a geometry_msgs/msg/PoseArray, got {type(msg).__name__}")
    frame_id = read_frame_id(msg, f)
    poses = msg.poses
    if isinstance(poses, str | bytes) or not isinstance(poses, Sequence):
        raise SceneInputError(f"{f}.poses", f"not a list of Pose ({type(poses).__name__})")
    check_pose_count(len(poses), f"{f}.poses", min_poses)
    rows = []
    for i, pose in enumerate(poses):  # P is a few hundred: a loop over message objects is unavoidable
        try:
            p, q = pose.position, pose.orientation
            row = (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
        except AttributeError:
            raise SceneInputError(f"{f}.poses[{i}]", f"not a Pose ({type(pose).__name__})") from None
        for j, v in enumerate(row):
            if not is_real(v):
                raise SceneInputError(
                    f"{f}.poses[{i}].{POSE_COMPONENTS[j]}", f"not a number ({type(v).__name__} {v!r:.40})"
                )
        rows.append(row)
    arr = np.array(rows, dtype=np.float64)
    check_finite(arr, f"{f}.poses", POSE_COMPONENTS)
    return PathArray(poses=_normalise_path(arr, f), frame_id=frame_id, normalized=_count_non_unit(arr))


def _count_non_unit(arr: NDArray[np.float64]) -> int:
    norms = quaternion_norms(arr[:, 3:])
    return int(np.count_nonzero(np.abs(1.0 - norms) > _UNIT_TOL))


def _normalise_path(arr: NDArray[np.float64], f: str) -> NDArray[np.float64]:
    """Normalise quaternions (reject zero ones) and make them sign-continuous."""
    out = np.array(arr, dtype=np.float64)
    q = out[:, 3:]
    check_quaternions(q, f"{f}.poses")
    # scaled by the largest component first: a norm above the float range (components ~1e308) stays finite
    q /= np.abs(q).max(axis=1)[:, None]
    q /= np.linalg.norm(q, axis=1)[:, None]
    if len(q) > 1:
        # flip q[i] when it points away from q[i-1]: the sign of pose i is the product of the signs
        # of all consecutive dot products up to i (vectorised sequential flip).
        dots = np.einsum("ij,ij->i", q[1:], q[:-1])
        signs = np.cumprod(np.where(dots < 0.0, -1.0, 1.0))
        q[1:] *= signs[:, None]
    return out


def array_to_pose_array(poses: ArrayLike, frame_id: str, stamp: Time | None = None) -> PoseArray:
    """Build a ``geometry_msgs/PoseArray``.

    Parameters
    ----------
    poses : array_like, shape (P, 7)
        ``x, y, z, qx, qy, qz, qw`` in frame ``frame_id`` (written as given, not normalised).
    frame_id : str
        ``header.frame_id``.
    stamp : builtin_interfaces.msg.Time, optional
        ``header.stamp`` (zero if None).
    """
    arr = np.asarray(poses, dtype=np.float64)
    if arr.size == 0:
        arr = arr.reshape(0, 7)
    if arr.ndim != 2 or arr.shape[1] != 7:
        raise ValueError(f"poses: shape {arr.shape}, expected (P, 7)")
    msg = PoseArray(header=make_header(frame_id, stamp))
    out = []
    for x, y, z, qx, qy, qz, qw in arr.tolist():
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = x, y, z
        o = pose.orientation
        o.x, o.y, o.z, o.w = qx, qy, qz, qw
        out.append(pose)
    msg.poses = out
    return msg


def msgs_to_points(msgs: Sequence[Point], field_name: str = "points") -> NDArray[np.float64]:
    """List of ``geometry_msgs/Point`` -> validated (K, 3) float64 array.

    Raises
    ------
    SceneInputError
        ``"<field_name>[i]: ..."`` for an element that is not a point or has a non-finite coordinate.
    """
    f = field_name
    if isinstance(msgs, str | bytes) or not isinstance(msgs, Sequence):
        raise SceneInputError(f, f"not a list of Point ({type(msgs).__name__})")
    rows = []
    for i, m in enumerate(msgs):
        try:
            row = (m.x, m.y, m.z)
        except AttributeError:
            raise SceneInputError(f"{f}[{i}]", f"not a Point ({type(m).__name__})") from None
        for j, v in enumerate(row):
            if not is_real(v):
                raise SceneInputError(f"{f}[{i}].{'xyz'[j]}", f"not a number ({type(v).__name__} {v!r:.40})")
        rows.append(row)
    if not rows:
        return np.zeros((0, 3), dtype=np.float64)
    arr = np.array(rows, dtype=np.float64)
    check_finite(arr, f, "xyz")
    return arr
