"""``sensor_msgs/PointCloud2`` <-> (N, 3) point arrays.

Everything a cloud message may carry is checked here; a problem raises
:class:`~...core.validation.SceneInputError` naming the field path and the reason, e.g.
``forbidden.fields: no 'z' field (have: x, y, intensity)``. Non-finite points are not errors: they are dropped
and counted (:attr:`CloudArray.dropped_nonfinite`), as a depth camera marks its holes with NaN.

All cloud work is numpy-vectorised (strided views over the message buffer, no per-point Python
loop), so a 1M-point cloud converts in milliseconds.
"""

from __future__ import annotations

import array
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from builtin_interfaces.msg import Time
from numpy.typing import ArrayLike, DTypeLike, NDArray
from sensor_msgs.msg import PointCloud2, PointField

from ...core.validation import SceneInputError
from .fields import is_real, make_header, read_bytes, read_flag, read_frame_id, read_uint

__all__ = ["DATATYPE_NAMES", "REGION_FIELD", "CloudArray", "array_to_cloud", "cloud_to_array"]

#: The optional per-point field of a forbidden cloud: the index of the region (``liver``, ``vessel``) each point
#: belongs to, an integer PointField (UINT8 ... UINT32, or a signed type with values >= 0). A cloud without it is
#: one unnamed region. The names of the indices travel beside the cloud (``scene/forbidden_regions``, PlanScene).
REGION_FIELD = "region"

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
_INTEGER_DATATYPES = (PointField.INT8, PointField.UINT8, PointField.INT16, PointField.UINT16, PointField.INT32,
                      PointField.UINT32)
_XYZ = ("x", "y", "z")


def _datatype_name(datatype: object) -> str:
    if isinstance(datatype, int | np.integer) and not isinstance(datatype, bool):
        return DATATYPE_NAMES.get(int(datatype), "unknown")
    return "not an integer"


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
    regions : array, shape (M,) or (0,), int64
        The :data:`REGION_FIELD` of each kept point; empty when the cloud has no such field (one unnamed region).
    """

    points: NDArray[np.float64]
    frame_id: str
    dropped_nonfinite: int = 0
    regions: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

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
    cloud whatever its fields say (an empty forbidden region, F_f = 0). An optional integer field
    :data:`REGION_FIELD` gives each point's region index (:attr:`CloudArray.regions`).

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
    frame_id = read_frame_id(msg, f)
    height = read_uint(getattr(msg, "height", None), f"{f}.height")
    width = read_uint(getattr(msg, "width", None), f"{f}.width")
    point_step = read_uint(getattr(msg, "point_step", None), f"{f}.point_step")
    row_step = read_uint(getattr(msg, "row_step", None), f"{f}.row_step")
    big_endian = read_flag(getattr(msg, "is_bigendian", None), f"{f}.is_bigendian")

    data = read_bytes(msg.data, f"{f}.data")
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
        if not (is_real(datatype) and isinstance(datatype, int | np.integer)) or (
            int(datatype) not in _XYZ_DATATYPES
        ):
            raise SceneInputError(
                f"{path}.datatype",
                f"{datatype!r:.20} ({_datatype_name(datatype)}) is not FLOAT32 (7) or FLOAT64 (8)",
            )
        count = read_uint(getattr(pf, "count", None), f"{path}.count")
        if count != 1:
            raise SceneInputError(f"{path}.count", f"{count}, expected 1")
        offset = read_uint(getattr(pf, "offset", None), f"{path}.offset")
        dtype = _DATATYPE_TO_NUMPY[int(datatype)].newbyteorder(">" if big_endian else "<")
        if point_step < offset + dtype.itemsize:
            raise SceneInputError(
                f"{f}.point_step",
                f"{point_step} < offset + size of {axis!r} ({offset} + {dtype.itemsize} = "
                f"{offset + dtype.itemsize})",
            )
        xyz[axis] = (offset, dtype)

    region = _region_layout(fields, names, point_step, big_endian, f)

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
    regions = np.zeros(0, dtype=np.int64)
    if region is not None:
        regions = np.ndarray((height, width), dtype=region[1], buffer=data, offset=region[0],
                             strides=(row_step, point_step)).astype(np.int64).ravel()
        if regions.size and int(regions.min()) < 0:
            raise SceneInputError(f"{f}.fields ({REGION_FIELD!r})", f"region index {int(regions.min())}: indices "
                                                                   "are >= 0")
    finite = np.isfinite(points)
    if finite.all():
        dropped = 0
    else:
        keep = finite[:, 0] & finite[:, 1] & finite[:, 2]
        dropped = int(n - np.count_nonzero(keep))
        points = points[keep]
        regions = regions[keep] if regions.size else regions
    return CloudArray(points=points, frame_id=frame_id, dropped_nonfinite=dropped, regions=regions)


def _region_layout(fields: Sequence[Any], names: Sequence[Any], point_step: int, big_endian: bool,
                   f: str) -> tuple[int, np.dtype] | None:
    """(offset, dtype) of the optional :data:`REGION_FIELD` of a cloud, None when it has none; a
    SceneInputError names a region field that is not one integer inside the point."""
    idx = [i for i, n in enumerate(names) if n == REGION_FIELD]
    if not idx:
        return None
    path = f"{f}.fields[{idx[0]}] ({REGION_FIELD!r})"
    if len(idx) > 1:
        raise SceneInputError(f"{f}.fields", f"{len(idx)} fields named {REGION_FIELD!r}")
    pf = fields[idx[0]]
    datatype = getattr(pf, "datatype", None)
    if not isinstance(datatype, int | np.integer) or int(datatype) not in _INTEGER_DATATYPES:
        raise SceneInputError(f"{path}.datatype", f"{datatype!r:.20} ({_datatype_name(datatype)}) is not an integer "
                                                  "type (INT8 ... UINT32)")
    if read_uint(getattr(pf, "count", None), f"{path}.count") != 1:
        raise SceneInputError(f"{path}.count", f"{pf.count}, expected 1")
    offset = read_uint(getattr(pf, "offset", None), f"{path}.offset")
    dtype = _DATATYPE_TO_NUMPY[int(datatype)].newbyteorder(">" if big_endian else "<")
    if point_step < offset + dtype.itemsize:
        raise SceneInputError(f"{f}.point_step", f"{point_step} < offset + size of {REGION_FIELD!r} ({offset} + "
                                                 f"{dtype.itemsize})")
    return offset, dtype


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

    byteorder: Literal[">", "<"] = ">" if big_endian else "<"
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
    msg.header = make_header(frame_id, stamp)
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
