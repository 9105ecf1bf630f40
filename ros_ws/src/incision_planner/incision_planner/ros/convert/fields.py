"""Readers of single message fields, each raising :class:`~...core.validation.SceneInputError` naming the field.

The message classes do not check field types unless ``ROS_PYTHON_CHECK_FIELDS=1``, so anything may be in a
received or hand-built message: every value is checked before it is used.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from numpy.typing import NDArray
from std_msgs.msg import Header

from ...core.validation import SceneInputError


def read_uint(value: object, field: str) -> int:
    """A non-negative integer, or SceneInputError."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise SceneInputError(field, f"not an integer ({type(value).__name__} {value!r:.40})")
    if value < 0:
        raise SceneInputError(field, f"negative ({value})")
    return int(value)


def read_flag(value: object, field: str) -> bool:
    """A bool (or the integers 0 and 1), or SceneInputError."""
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer) and value in (0, 1):
        return bool(value)
    raise SceneInputError(field, f"not a bool ({type(value).__name__} {value!r:.40})")


def read_frame_id(msg: object, field: str) -> str:
    """``msg.header.frame_id`` ("" if unset), or SceneInputError naming ``<field>.header.frame_id``."""
    header = getattr(msg, "header", None)
    frame = getattr(header, "frame_id", None)
    if not isinstance(frame, str):
        raise SceneInputError(f"{field}.header.frame_id", f"not a string ({type(frame).__name__})")
    return frame


def read_bytes(data: object, field: str) -> NDArray[np.uint8]:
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


def is_real(value: object) -> bool:
    """Whether a message field holds a real number (int or float, numpy or not; not a bool)."""
    return isinstance(value, float | int | np.floating | np.integer) and not isinstance(value, bool | np.bool_)


def make_header(frame_id: str, stamp: Any) -> Header:
    """A ``std_msgs/Header``; ``stamp`` a ``builtin_interfaces/Time``, an ``rclpy.time.Time`` or None (zero)."""
    if stamp is None:
        stamp = Time()
    elif not isinstance(stamp, Time) and hasattr(stamp, "to_msg"):
        stamp = stamp.to_msg()
    return Header(stamp=stamp, frame_id=frame_id)
