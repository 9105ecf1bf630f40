"""Message <-> array conversions and scene-input validation.

This module is the only place where scene messages (``sensor_msgs/PointCloud2``,
``geometry_msgs/PoseArray``, ``geometry_msgs/Point[]``) become numpy arrays for ``core/`` and back.
Everything that arrives from the outside is checked here, at the public edge; a problem raises
:class:`SceneInputError`, whose ``str()`` names the field path and the reason, e.g.::

    forbidden.fields: no 'z' field (have: x, y, intensity)
    path.poses[3].orientation: zero quaternion (norm 0)
    tumour.header.frame_id: 'camera' differs from forbidden.header.frame_id 'base'

so a node can put it verbatim in the service response and the log.

Non-fatal findings are not errors: non-finite cloud points are dropped and counted
(:attr:`CloudArray.dropped_nonfinite`), non-unit quaternions are normalised and counted
(:attr:`PathArray.normalized`); :func:`scene_from_msgs` collects them as human-readable notes.

All cloud work is numpy-vectorised (strided views over the message buffer, no per-point Python
loop), so a 1M-point cloud converts in milliseconds.
"""

from __future__ import annotations

import array
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseArray
from numpy.typing import ArrayLike, DTypeLike, NDArray
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

__all__ = [
    "DATATYPE_NAMES",
    "DEFAULT_K1",
    "DEFAULT_MAX_STEP_M",
    "DEFAULT_MAX_STEP_RAD",
    "MIN_JERK_PEAK_FACTOR",
    "CloudArray",
    "PathArray",
    "SceneArrays",
    "SceneInputError",
    "array_to_cloud",
    "array_to_pose_array",
    "check_frames",
    "check_path_spacing",
    "cloud_to_array",
    "describe",
    "msgs_to_points",
    "points_to_msgs",
    "pose_array_to_array",
    "scene_from_msgs",
]

# --------------------------------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------------------------------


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
# PointField datatypes
# --------------------------------------------------------------------------------------------------

#: PointField datatype constant -> name, for messages.
DATATYPE_NAMES: dict[int, str] = {
    PointField.INT8: "INT8",
    PointField.UINT8: "UINT8",
    PointField.INT16: "INT16",
    PointField.UINT16: "UINT16",
    PointField.INT32: "INT32",
    PointField.UINT32: "UINT32",
    PointField.FLOAT32: "FLOAT32",
    PointField.FLOAT64: "FLOAT64",
}

_DATATYPE_TO_NUMPY: dict[int, np.dtype] = {
    PointField.INT8: np.dtype(np.int8),
    PointField.UINT8: np.dtype(np.uint8),
    PointField.INT16: np.dtype(np.int16),
    PointField.UINT16: np.dtype(np.uint16),
    PointField.INT32: np.dtype(np.int32),
    PointField.UINT32: np.dtype(np.uint32),
    PointField.FLOAT32: np.dtype(np.float32),
    PointField.FLOAT64: np.dtype(np.float64),
}
_NUMPY_TO_DATATYPE: dict[np.dtype, int] = {v: k for k, v in _DATATYPE_TO_NUMPY.items()}
_XYZ_DATATYPES = (PointField.FLOAT32, PointField.FLOAT64)
_XYZ = ("x", "y", "z")


def _datatype_name(datatype: object) -> str:
    if isinstance(datatype, int | np.integer) and not isinstance(datatype, bool):
        return DATATYPE_NAMES.get(int(datatype), "unknown")
    return "not an integer"


# --------------------------------------------------------------------------------------------------
# small validation helpers (the message classes do not check field types unless
# ROS_PYTHON_CHECK_FIELDS=1, so anything may be in a received or hand-built message)
# --------------------------------------------------------------------------------------------------


def _uint(value: object, field: str) -> int:
    """A non-negative integer, or SceneInputError."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise SceneInputError(field, f"not an integer ({type(value).__name__} {value!r:.40})")
    if value < 0:
        raise SceneInputError(field, f"negative ({value})")
    return int(value)


def _flag(value: object, field: str) -> bool:
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer) and value in (0, 1):
        return bool(value)
    raise SceneInputError(field, f"not a bool ({type(value).__name__} {value!r:.40})")


def _frame_id(msg: object, field: str) -> str:
    header = getattr(msg, "header", None)
    frame = getattr(header, "frame_id", None)
    if not isinstance(frame, str):
        raise SceneInputError(f"{field}.header.frame_id", f"not a string ({type(frame).__name__})")
    return frame


def _as_bytes(data: object, field: str) -> NDArray[np.uint8]:
    """The message ``data`` as a flat uint8 array (zero-copy for array.array('B'), bytes, ndarray)."""
    try:
        view = memoryview(data)  # type: ignore[arg-type]
    except TypeError:
        view = None
    if view is not None:
        if view.itemsize != 1:
            raise SceneInputError(field, f"buffer of item type {view.format!r}, expected bytes")
        try:
            return np.frombuffer(view, dtype=np.uint8)
        except (TypeError, ValueError) as exc:
            raise SceneInputError(field, f"unreadable buffer ({exc})") from None
    if isinstance(data, str) or not isinstance(data, Sequence):
        raise SceneInputError(field, f"not a byte sequence ({type(data).__name__})")
    if not all(isinstance(v, int | np.integer) and not isinstance(v, bool) and 0 <= v < 256 for v in data):
        raise SceneInputError(field, "not a sequence of integers in [0, 255]")
    return np.asarray(data, dtype=np.int64).astype(np.uint8).reshape(-1)


def _is_real(value: object) -> bool:
    return isinstance(value, float | int | np.floating | np.integer) and not isinstance(
        value, bool | np.bool_
    )


# --------------------------------------------------------------------------------------------------
# clouds
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CloudArray:
    """A validated point cloud.

    Attributes
    ----------
    points : array, shape (M, 3), float64
        Finite points, in frame ``frame_id``, in the cloud's row-major (row, column) order with the
        non-finite points removed.
    frame_id : str
        ``header.frame_id`` of the message ("" if unset).
    dropped_nonfinite : int
        How many points had a NaN/Inf coordinate and were dropped.
    """

    points: NDArray[np.float64]
    frame_id: str
    dropped_nonfinite: int = 0

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def size(self) -> int:
        """Number of (finite) points M."""
        return int(self.points.shape[0])


def cloud_to_array(msg: PointCloud2, field_name: str = "cloud") -> CloudArray:
    """Read x, y, z of a ``sensor_msgs/PointCloud2`` into a finite (M, 3) float64 array.

    Accepts any layout a driver may publish: x/y/z of datatype FLOAT32 (7) or FLOAT64 (8), each at
    any offset with ``count == 1``, in any order, among any extra fields (intensity, rgb, ...);
    little- or big-endian (``is_bigendian``); unorganised (``height == 1``) or organised
    (``height > 1``, e.g. a depth camera); padding at the end of each point and of each row
    (``row_step >= width * point_step``). A cloud with no points and no data is a valid empty
    cloud whatever its fields say (an empty forbidden region, F_f = 0).

    Parameters
    ----------
    msg : sensor_msgs.msg.PointCloud2
        The cloud, points in frame ``msg.header.frame_id``.
    field_name : str
        Prefix of error field paths, e.g. ``"forbidden"`` or ``"tumour"``.

    Returns
    -------
    CloudArray
        ``points`` shape (M, 3) float64, M = width * height - dropped_nonfinite, same frame.

    Raises
    ------
    SceneInputError
        Not a cloud; missing, duplicated or non-float x/y/z; ``count != 1``;
        ``point_step < offset + size`` of an x/y/z field; ``row_step < width * point_step``;
        ``len(data) != row_step * height``.
    """
    f = field_name
    if msg is None or not hasattr(msg, "fields") or not hasattr(msg, "data"):
        raise SceneInputError(f, f"expected a sensor_msgs/msg/PointCloud2, got {type(msg).__name__}")
    frame_id = _frame_id(msg, f)
    height = _uint(getattr(msg, "height", None), f"{f}.height")
    width = _uint(getattr(msg, "width", None), f"{f}.width")
    point_step = _uint(getattr(msg, "point_step", None), f"{f}.point_step")
    row_step = _uint(getattr(msg, "row_step", None), f"{f}.row_step")
    big_endian = _flag(getattr(msg, "is_bigendian", None), f"{f}.is_bigendian")

    data = _as_bytes(msg.data, f"{f}.data")
    if width * height == 0 and data.size == 0:
        # An empty cloud is valid (an empty forbidden region: F_f = 0) whatever its layout says;
        # publishers of "nothing" often leave fields and point_step unset.
        return CloudArray(points=np.zeros((0, 3), dtype=np.float64), frame_id=frame_id, dropped_nonfinite=0)

    fields = msg.fields
    if isinstance(fields, str | bytes) or not isinstance(fields, Sequence):
        raise SceneInputError(f"{f}.fields", f"not a list of PointField ({type(fields).__name__})")
    names = [getattr(pf, "name", None) for pf in fields]
    have = ", ".join(str(n) for n in names) or "none"
    xyz: dict[str, tuple[int, np.dtype]] = {}
    for axis in _XYZ:
        idx = [i for i, n in enumerate(names) if isinstance(n, str) and n == axis]
        if not idx:
            raise SceneInputError(f"{f}.fields", f"no {axis!r} field (have: {have})")
        if len(idx) > 1:
            raise SceneInputError(f"{f}.fields", f"{len(idx)} fields named {axis!r} (have: {have})")
        pf = fields[idx[0]]
        path = f"{f}.fields[{idx[0]}] ({axis!r})"
        datatype = getattr(pf, "datatype", None)
        if not (_is_real(datatype) and isinstance(datatype, int | np.integer)) or (
            int(datatype) not in _XYZ_DATATYPES
        ):
            raise SceneInputError(
                f"{path}.datatype",
                f"{datatype!r:.20} ({_datatype_name(datatype)}) is not FLOAT32 (7) or FLOAT64 (8)",
            )
        count = _uint(getattr(pf, "count", None), f"{path}.count")
        if count != 1:
            raise SceneInputError(f"{path}.count", f"{count}, expected 1")
        offset = _uint(getattr(pf, "offset", None), f"{path}.offset")
        dtype = _DATATYPE_TO_NUMPY[int(datatype)].newbyteorder(">" if big_endian else "<")
        if point_step < offset + dtype.itemsize:
            raise SceneInputError(
                f"{f}.point_step",
                f"{point_step} < offset + size of {axis!r} ({offset} + {dtype.itemsize} = "
                f"{offset + dtype.itemsize})",
            )
        xyz[axis] = (offset, dtype)

    if row_step < width * point_step:
        raise SceneInputError(
            f"{f}.row_step",
            f"{row_step} < width * point_step ({width} * {point_step} = {width * point_step})",
        )
    if data.size != row_step * height:
        raise SceneInputError(
            f"{f}.data",
            f"length {data.size} != row_step * height ({row_step} * {height} = {row_step * height})",
        )

    n = width * height
    # Copy each coordinate from a zero-copy strided view over the (height, width) grid (the checks
    # above guarantee it lies inside the buffer) into a native-order array of the same float type
    # (plain strided copy, byte swap if big-endian), then widen to float64 once: ~3x faster than
    # casting while gathering.
    same = len({dtype for _, dtype in xyz.values()}) == 1
    gather = xyz["x"][1].newbyteorder("=") if same else np.dtype(np.float64)
    points = np.empty((n, 3), dtype=gather)
    # invalid="ignore": casting a signalling NaN payload sets the FP invalid flag; NaNs are dropped below
    with np.errstate(invalid="ignore"):
        if n:
            grid = points.reshape(height, width, 3)
            for k, axis in enumerate(_XYZ):
                offset, dtype = xyz[axis]
                grid[:, :, k] = np.ndarray(
                    (height, width), dtype=dtype, buffer=data, offset=offset, strides=(row_step, point_step)
                )
        points = points.astype(np.float64, copy=False)
    finite = np.isfinite(points)
    if finite.all():
        dropped = 0
    else:
        keep = finite[:, 0] & finite[:, 1] & finite[:, 2]
        dropped = int(n - np.count_nonzero(keep))
        points = points[keep]
    return CloudArray(points=points, frame_id=frame_id, dropped_nonfinite=dropped)


def array_to_cloud(
    points: ArrayLike,
    frame_id: str,
    stamp: Time | None = None,
    *,
    dtype: DTypeLike = np.float32,
    extra_fields: Mapping[str, ArrayLike] | None = None,
    field_order: Sequence[str] | None = None,
    big_endian: bool = False,
    height: int = 1,
    row_padding: int = 0,
    point_padding: int = 0,
) -> PointCloud2:
    """Build a ``sensor_msgs/PointCloud2`` from points (and optional extra per-point fields).

    The defaults (float32 x, y, z packed at offsets 0, 4, 8, little-endian, ``height == 1``, no
    padding) are what the nodes publish; the options exist so tests can produce any layout.

    Parameters
    ----------
    points : array_like, shape (N, 3)
        Points in frame ``frame_id``. Non-finite values are written as they are
        (``is_dense`` is then False).
    frame_id : str
        ``header.frame_id``.
    stamp : builtin_interfaces.msg.Time, optional
        ``header.stamp`` (zero if None). An ``rclpy.time.Time`` is accepted too (``.to_msg()``).
    dtype : {np.float32, np.float64}
        Datatype of x, y, z.
    extra_fields : mapping of str to array_like, shape (N,), optional
        Extra per-point fields, e.g. ``{"intensity": f32, "rgb": u32}``; the dtype of each array
        (int8 ... uint32, float32, float64) gives the PointField datatype.
    field_order : sequence of str, optional
        Order of the fields in the point (a permutation of x, y, z and the extra names); offsets are
        packed in this order. Default: x, y, z, then the extras.
    big_endian : bool
        Write big-endian data (``is_bigendian``).
    height : int
        Rows of an organised cloud; N must be a multiple of it (``width = N // height``).
    row_padding : int
        Bytes appended to each row (``row_step = width * point_step + row_padding``).
    point_padding : int
        Bytes appended to each point (``point_step = sum of field sizes + point_padding``).

    Returns
    -------
    sensor_msgs.msg.PointCloud2
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        if pts.size == 0:
            pts = pts.reshape(0, 3)
        else:
            raise ValueError(f"points: shape {pts.shape}, expected (N, 3)")
    n = pts.shape[0]
    xyz_dtype = np.dtype(dtype)
    if xyz_dtype not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise ValueError(f"dtype: {xyz_dtype}, expected float32 or float64")
    if height < 1 or n % height:
        raise ValueError(f"height: {n} points cannot be arranged in {height} rows")
    if row_padding < 0 or point_padding < 0:
        raise ValueError("row_padding and point_padding must be >= 0")
    width = n // height

    byteorder = ">" if big_endian else "<"
    # cast once (contiguous) so the per-field writes below are plain strided copies
    cast = pts.astype(xyz_dtype.newbyteorder(byteorder))
    columns: dict[str, NDArray[Any]] = {axis: cast[:, k] for k, axis in enumerate(_XYZ)}
    types: dict[str, np.dtype] = dict.fromkeys(_XYZ, xyz_dtype)
    for name, values in (extra_fields or {}).items():
        if name in columns:
            raise ValueError(f"extra_fields: duplicate field name {name!r}")
        col = np.asarray(values)
        if col.shape != (n,):
            raise ValueError(f"extra_fields[{name!r}]: shape {col.shape}, expected ({n},)")
        if col.dtype not in _NUMPY_TO_DATATYPE:
            raise ValueError(f"extra_fields[{name!r}]: dtype {col.dtype} has no PointField datatype")
        columns[name] = col
        types[name] = col.dtype
    order = list(field_order) if field_order is not None else list(columns)
    if sorted(order) != sorted(columns):
        raise ValueError(f"field_order: {order} is not a permutation of {list(columns)}")

    offsets: dict[str, int] = {}
    offset = 0
    for name in order:
        offsets[name] = offset
        offset += types[name].itemsize
    point_step = offset + point_padding
    row_step = width * point_step + row_padding

    buf = np.zeros(row_step * height, dtype=np.uint8)
    if n:
        for name in order:
            view = np.ndarray(
                (height, width),
                dtype=types[name].newbyteorder(byteorder),
                buffer=buf,
                offset=offsets[name],
                strides=(row_step, point_step),
            )
            view[...] = columns[name].reshape(height, width)

    msg = PointCloud2()
    msg.header = _header(frame_id, stamp)
    msg.height = height
    msg.width = width
    msg.fields = [
        PointField(name=name, offset=offsets[name], datatype=_NUMPY_TO_DATATYPE[types[name]], count=1)
        for name in order
    ]
    msg.is_bigendian = bool(big_endian)
    msg.point_step = point_step
    msg.row_step = row_step
    data = array.array("B")
    data.frombytes(buf)
    msg.data = data
    msg.is_dense = bool(np.isfinite(pts).all())
    return msg


def _header(frame_id: str, stamp: Any) -> Header:
    if stamp is None:
        stamp = Time()
    elif not isinstance(stamp, Time) and hasattr(stamp, "to_msg"):
        stamp = stamp.to_msg()
    return Header(stamp=stamp, frame_id=frame_id)


# --------------------------------------------------------------------------------------------------
# paths
# --------------------------------------------------------------------------------------------------

_UNIT_TOL = 1e-6
_POSE_COMPONENTS = (
    *(f"position.{c}" for c in "xyz"),
    *(f"orientation.{c}" for c in "xyzw"),
)
_ZERO_TOL = 1e-9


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
    frame_id = _frame_id(msg, f)
    poses = msg.poses
    if isinstance(poses, str | bytes) or not isinstance(poses, Sequence):
        raise SceneInputError(f"{f}.poses", f"not a list of Pose ({type(poses).__name__})")
    count = len(poses)
    if count == 0:
        raise SceneInputError(f"{f}.poses", f"empty, a path needs at least {min_poses} poses")
    if count < min_poses:
        raise SceneInputError(
            f"{f}.poses", f"only {count} pose{'s' if count != 1 else ''}, a path needs at least {min_poses}"
        )
    rows = []
    for i, pose in enumerate(poses):  # P is a few hundred: a loop over message objects is unavoidable
        try:
            p, q = pose.position, pose.orientation
            row = (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
        except AttributeError:
            raise SceneInputError(f"{f}.poses[{i}]", f"not a Pose ({type(pose).__name__})") from None
        for j, v in enumerate(row):
            if not _is_real(v):
                raise SceneInputError(
                    f"{f}.poses[{i}].{_POSE_COMPONENTS[j]}", f"not a number ({type(v).__name__} {v!r:.40})"
                )
        rows.append(row)
    arr = np.array(rows, dtype=np.float64)
    bad = ~np.isfinite(arr)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise SceneInputError(f"{f}.poses[{i}].{_POSE_COMPONENTS[j]}", f"non-finite value ({arr[i, j]})")
    return PathArray(poses=_normalise_path(arr, f), frame_id=frame_id, normalized=_count_non_unit(arr))


def _quat_norms(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row norms of (P, 4) quaternions without overflow for huge components (|q_i| > 1e154)."""
    with np.errstate(over="ignore", under="ignore"):
        norms = np.linalg.norm(q, axis=1)
    bad = ~np.isfinite(norms) | (norms < 1e-150)  # overflow or underflow of the squares: rescale
    if bad.any():
        scale = np.abs(q[bad]).max(axis=1)
        safe = np.where(scale > 0.0, scale, 1.0)
        norms[bad] = scale * np.linalg.norm(q[bad] / safe[:, None], axis=1)
    return norms


def _count_non_unit(arr: NDArray[np.float64]) -> int:
    norms = _quat_norms(arr[:, 3:])
    return int(np.count_nonzero(np.abs(1.0 - norms) > _UNIT_TOL))


def _normalise_path(arr: NDArray[np.float64], f: str) -> NDArray[np.float64]:
    """Normalise quaternions (reject zero ones) and make them sign-continuous."""
    out = np.array(arr, dtype=np.float64)
    q = out[:, 3:]
    norms = _quat_norms(q)
    zero = norms < _ZERO_TOL
    if zero.any():
        i = int(np.flatnonzero(zero)[0])
        raise SceneInputError(
            f"{f}.poses[{i}].orientation", f"zero quaternion (norm {norms[i]:.3g}), not a rotation"
        )
    q /= norms[:, None]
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
    msg = PoseArray(header=_header(frame_id, stamp))
    out = []
    for x, y, z, qx, qy, qz, qw in arr.tolist():
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = x, y, z
        o = pose.orientation
        o.x, o.y, o.z, o.w = qx, qy, qz, qw
        out.append(pose)
    msg.poses = out
    return msg


# --------------------------------------------------------------------------------------------------
# path spacing
# --------------------------------------------------------------------------------------------------

#: Per-pose resolution bound: consecutive poses at most 1 cm apart (the candidate grid step and the
#: tumour radius rho of the paper are 1 cm) ...
DEFAULT_MAX_STEP_M = 0.01
#: ... and at most 0.2 rad (11.5 deg) apart in orientation.
DEFAULT_MAX_STEP_RAD = 0.2
#: Stiffness of the path-tracking PD law (paper defaults k1 = 1000, d1 = 63.2 = 2 sqrt(k1): zeta = 1).
DEFAULT_K1 = 1000.0
#: Peak of ds/dtau of the minimum-jerk time law s = 10 tau^3 - 15 tau^4 + 6 tau^5 (at tau = 1/2).
MIN_JERK_PEAK_FACTOR = 1.875


def _rotation_angles(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Angles (rad) between consecutive unit quaternions, shape (P-1,); sign-agnostic, accurate at 0."""
    d_minus = np.linalg.norm(q[1:] - q[:-1], axis=1)
    d_plus = np.linalg.norm(q[1:] + q[:-1], axis=1)
    chord = np.minimum(np.minimum(d_minus, d_plus), np.sqrt(2.0))  # |q1 - q2| = 2 sin(theta / 4)
    return 4.0 * np.arcsin(chord / 2.0)


def check_path_spacing(
    poses: ArrayLike,
    duration_s: float,
    dt: float,
    max_step_m: float = DEFAULT_MAX_STEP_M,
    max_step_rad: float = DEFAULT_MAX_STEP_RAD,
    *,
    k1: float = DEFAULT_K1,
    peak_factor: float = MIN_JERK_PEAK_FACTOR,
    field_name: str = "path",
) -> None:
    """Reject paths whose consecutive poses are too far apart for the step size.

    The planner turns the P poses into a desired trajectory (C2 splines through the poses, poses
    reached at a rate of (P - 1) / duration_s per second, scaled by the time law) and tracks it with
    the PD law of eq. 15 (stiffness k1, damping d1 = 2 sqrt(k1): critically damped) integrated at
    ``dt``. Two bounds, each per gap i -> i+1:

    1. **Resolution**: ``|p[i+1] - p[i]| <= max_step_m`` (1 cm) and the rotation angle
       ``<= max_step_rad`` (0.2 rad). Between samples the spline is an interpolation the surgeon
       never drew; 1 cm is the candidate grid step and the tumour radius rho, the scale at which
       the costs F_f and F_delta change, so the path must be resolved finer than that.
    2. **Trackability**: the desired speed implied by the spacing,
       ``v_i = peak_factor * gap_i * (P - 1) / duration_s`` (its peak under the minimum-jerk time
       law, peak_factor = 1.875; use 1 for a uniform time law), must stay below
       ``omega_n * max_step`` with ``omega_n = sqrt(k1)`` (31.6 rad/s): within one closed-loop time
       constant ``1 / omega_n`` (32 ms) the target moves at most one resolution step. At
       dt = 2 ms that is also at most ``omega_n * dt * max_step`` = 0.63 mm (0.013 rad) per
       integration step, below the 2 mm spacing of the forbidden cloud, so the per-step proximity
       checks cannot step over the cloud. The bound is 0.32 m/s and 6.3 rad/s with the defaults.

    The built-in nephrectomy path (361 poses, 10 s) has gaps of 0.19 mm and 0.017 rad, peak speeds
    13 mm/s and 1.2 rad/s: far inside both bounds.

    Parameters
    ----------
    poses : array_like, shape (P, 7)
        ``x, y, z, qx, qy, qz, qw``, base frame (quaternions need not be unit or sign-continuous).
    duration_s : float
        Duration of the path, s (> 0).
    dt : float
        Integration step, s (0 < dt <= duration_s).
    max_step_m, max_step_rad : float
        Resolution bound per pose gap, m and rad.
    k1 : float
        PD stiffness; ``sqrt(k1)`` is the closed-loop natural frequency, rad/s.
    peak_factor : float
        Peak of ds/dtau of the time law (1.875 for minimum jerk).
    field_name : str
        Prefix of error field paths.

    Raises
    ------
    SceneInputError
        ``"path.poses[i]: ..."`` for the first pose i that is too far from pose i - 1; or
        ``"path.duration_s"`` / ``"path.dt"`` for a non-positive duration or step.
    """
    f = field_name
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 7:
        raise SceneInputError(f"{f}.poses", f"shape {arr.shape}, expected (P, 7)")
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise SceneInputError(f"{f}.duration_s", f"{duration_s} is not a positive duration")
    if not (math.isfinite(dt) and 0 < dt <= duration_s):
        raise SceneInputError(f"{f}.dt", f"{dt} is not in (0, duration_s = {duration_s}]")
    n_poses = arr.shape[0]
    if not np.isfinite(arr).all():
        i = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise SceneInputError(f"{f}.poses[{i}]", "non-finite value")
    norms = _quat_norms(arr[:, 3:])
    if n_poses and norms.min() < _ZERO_TOL:
        i = int(np.argmin(norms))
        raise SceneInputError(f"{f}.poses[{i}].orientation", "zero quaternion, not a rotation")
    if n_poses < 2:
        return
    rate = peak_factor * (n_poses - 1) / duration_s  # peak index rate, poses per second
    omega_n = math.sqrt(k1)
    with np.errstate(over="ignore"):  # absurd positions give inf gaps, rejected below
        gaps = np.linalg.norm(np.diff(arr[:, :3], axis=0), axis=1)
    angles = _rotation_angles(arr[:, 3:] / norms[:, None])

    lin_bound = min(max_step_m, omega_n * max_step_m / rate)
    ang_bound = min(max_step_rad, omega_n * max_step_rad / rate)
    bad_lin = np.flatnonzero(gaps > lin_bound)
    bad_ang = np.flatnonzero(angles > ang_bound)
    first = min(bad_lin[0] if bad_lin.size else n_poses, bad_ang[0] if bad_ang.size else n_poses)
    if first >= n_poses:
        return
    i = int(first) + 1
    if bad_lin.size and bad_lin[0] == first:
        gap, bound, unit, limit_step, limit_speed = gaps[first], lin_bound, "m", max_step_m, "m/s"
    else:
        gap, bound, unit, limit_step, limit_speed = angles[first], ang_bound, "rad", max_step_rad, "rad/s"
    speed = gap * rate
    if gap > limit_step:
        why = f"more than the {limit_step:g} {unit} resolution bound"
    else:
        why = (
            f"moves at {speed:.3g} {limit_speed} (peak), faster than the PD law tracks "
            f"(sqrt(k1) * {limit_step:g} = {omega_n * limit_step:.3g} {limit_speed}; "
            f"{speed * dt:.3g} {unit} per {dt:g} s step)"
        )
    raise SceneInputError(
        f"{f}.poses[{i}]",
        f"{gap:.4g} {unit} from {f}.poses[{i - 1}] (max {bound:.4g} {unit} for {n_poses} poses "
        f"over {duration_s:g} s): {why}; too far apart for the step size, resample the path",
    )


# --------------------------------------------------------------------------------------------------
# frames
# --------------------------------------------------------------------------------------------------


def check_frames(frames: Mapping[str, str], expected: str | None = None) -> str:
    """Check that the scene topics share one frame.

    Parameters
    ----------
    frames : mapping of str to str
        Topic (field) name -> its ``header.frame_id``, e.g. ``{"forbidden": "base", "path": "base"}``.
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


# --------------------------------------------------------------------------------------------------
# points
# --------------------------------------------------------------------------------------------------


def points_to_msgs(points: ArrayLike) -> list[Point]:
    """(K, 3) array -> list of ``geometry_msgs/Point`` (e.g. candidate incision points)."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.size == 0:
        return []
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"points: shape {arr.shape}, expected (K, 3)")
    return [Point(x=x, y=y, z=z) for x, y, z in arr.tolist()]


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
            if not _is_real(v):
                raise SceneInputError(f"{f}[{i}].{'xyz'[j]}", f"not a number ({type(v).__name__} {v!r:.40})")
        rows.append(row)
    if not rows:
        return np.zeros((0, 3), dtype=np.float64)
    arr = np.array(rows, dtype=np.float64)
    bad = ~np.isfinite(arr)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise SceneInputError(f"{f}[{i}].{'xyz'[j]}", f"non-finite value ({arr[i, j]})")
    return arr


# --------------------------------------------------------------------------------------------------
# the whole scene
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SceneArrays:
    """The scene topics, validated and converted, plus the non-fatal findings.

    Attributes
    ----------
    forbidden : CloudArray
        Forbidden region; may be empty (then F_f = 0).
    tumour : CloudArray or None
        Tumour cloud; None or empty disables F_delta.
    path : PathArray
        Planned tool-tip path.
    frame_id : str
        The common frame of all of them.
    notes : tuple of str
        Non-fatal findings for the service response and the log (dropped points, normalised
        quaternions, F_delta disabled, ...).
    """

    forbidden: CloudArray
    tumour: CloudArray | None
    path: PathArray
    frame_id: str
    notes: tuple[str, ...] = ()

    @property
    def f_delta_enabled(self) -> bool:
        """Whether there is a tumour to compute the pressure metric F_delta against."""
        return self.tumour is not None and len(self.tumour) > 0


def scene_from_msgs(
    forbidden: PointCloud2,
    tumour: PointCloud2 | None,
    path: PoseArray,
    *,
    duration_s: float,
    dt: float,
    expected_frame: str | None = None,
    max_step_m: float = DEFAULT_MAX_STEP_M,
    max_step_rad: float = DEFAULT_MAX_STEP_RAD,
    k1: float = DEFAULT_K1,
) -> SceneArrays:
    """Validate and convert the scene messages in one call (what the planner node does first).

    Parameters
    ----------
    forbidden : sensor_msgs.msg.PointCloud2
        Forbidden region cloud (error prefix ``"forbidden"``).
    tumour : sensor_msgs.msg.PointCloud2 or None
        Tumour cloud, or None if there is none (error prefix ``"tumour"``).
    path : geometry_msgs.msg.PoseArray
        Planned path (error prefix ``"path"``).
    duration_s, dt, max_step_m, max_step_rad, k1 : float
        See :func:`check_path_spacing`.
    expected_frame : str, optional
        Frame all topics must be in; see :func:`check_frames`.

    Raises
    ------
    SceneInputError
        The first problem found, naming the field.
    """
    notes: list[str] = []
    forbidden_arr = cloud_to_array(forbidden, "forbidden")
    tumour_arr = cloud_to_array(tumour, "tumour") if tumour is not None else None
    path_arr = pose_array_to_array(path, "path")
    frames = {"forbidden": forbidden_arr.frame_id, "path": path_arr.frame_id}
    if tumour_arr is not None:
        frames["tumour"] = tumour_arr.frame_id
    frame = check_frames(frames, expected_frame)
    check_path_spacing(path_arr.poses, duration_s, dt, max_step_m, max_step_rad, k1=k1)

    for name, cloud in (("forbidden", forbidden_arr), ("tumour", tumour_arr)):
        if cloud is not None and cloud.dropped_nonfinite:
            notes.append(f"{name}: dropped {cloud.dropped_nonfinite} non-finite point(s), {len(cloud)} left")
    if len(forbidden_arr) == 0:
        notes.append("forbidden: empty cloud, no forbidden region (F_f = 0)")
    if tumour_arr is None:
        notes.append("tumour: no tumour cloud, F_delta disabled")
    elif len(tumour_arr) == 0:
        notes.append("tumour: empty tumour cloud, F_delta disabled")
    if path_arr.normalized:
        notes.append(f"path: normalised {path_arr.normalized} non-unit quaternion(s)")
    return SceneArrays(forbidden_arr, tumour_arr, path_arr, frame, tuple(notes))


# --------------------------------------------------------------------------------------------------
# log lines
# --------------------------------------------------------------------------------------------------


def describe(value: CloudArray | PathArray | SceneArrays | NDArray[Any], name: str = "") -> str:
    """One-line summary for logs, e.g. ``"forbidden: 4005 points in 'base', bbox [...]"``."""
    prefix = f"{name}: " if name else ""
    if isinstance(value, SceneArrays):
        parts = [
            describe(value.forbidden, "forbidden"),
            describe(value.tumour, "tumour") if value.tumour is not None else "tumour: none",
            describe(value.path, "path"),
        ]
        return prefix + f"scene in {value.frame_id!r}; " + "; ".join(parts)
    if isinstance(value, CloudArray):
        text = f"{len(value)} points in {value.frame_id!r}"
        if len(value):
            lo, hi = value.points.min(axis=0), value.points.max(axis=0)
            text += f", bbox {np.round(lo, 4).tolist()}..{np.round(hi, 4).tolist()}"
        if value.dropped_nonfinite:
            text += f", {value.dropped_nonfinite} non-finite dropped"
        return prefix + text
    if isinstance(value, PathArray):
        gaps = np.linalg.norm(np.diff(value.positions, axis=0), axis=1)
        text = f"{len(value)} poses in {value.frame_id!r}, length {gaps.sum():.4g} m"
        if gaps.size:
            text += f", max gap {gaps.max():.3g} m"
        if value.normalized:
            text += f", {value.normalized} quaternion(s) normalised"
        return prefix + text
    arr = np.asarray(value)
    return prefix + f"array {arr.shape} {arr.dtype}"
