"""Exact-length CDR serialization of rclpy messages.

``rclpy.serialization.serialize_message`` returns the rmw's buffer, which can be longer than the CDR message and
holds uninitialised padding; readers such as ``rosbags`` reject it ("CDR message size mismatch"). This module
walks the message's rosidl introspection data and computes the exact size under rmw_fastrtps' encoding (XCDR1
little endian, 4-byte header, primitives aligned to their size up to 8), then cuts the buffer to it and zeroes
its padding, so a bag's bytes are deterministic. The encoding in detail: ``doc/design.md`` (Bags).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Any

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from rosidl_parser.definition import (
    AbstractNestedType,
    AbstractSequence,
    AbstractString,
    AbstractWString,
    Array,
    BasicType,
    NamespacedType,
)

from .errors import CdrError

__all__ = ["cdr_size", "exact_joint_state", "joint_state_cdrs", "serialize_exact", "stamps_of",
           "starts_with_header_and_string", "string_after_header", "trim_cdr"]

_ENCAPSULATION_HEADER_SIZE = 4
_CDR_LE = b"\x00\x01"

_PRIMITIVE_SIZES: dict[str, int] = {
    "boolean": 1,
    "octet": 1,
    "char": 1,
    "int8": 1,
    "uint8": 1,
    "int16": 2,
    "uint16": 2,
    "int32": 4,
    "uint32": 4,
    "float": 4,
    "int64": 8,
    "uint64": 8,
    "double": 8,
}

_FIELDS_CACHE: dict[type, tuple[tuple[str, Any], ...]] = {}


def _fields(cls: type) -> tuple[tuple[str, Any], ...]:
    cached = _FIELDS_CACHE.get(cls)
    if cached is None:
        try:
            names = list(cls.get_fields_and_field_types())  # type: ignore[attr-defined]
            slot_types = cls.SLOT_TYPES  # type: ignore[attr-defined]
        except AttributeError:
            raise TypeError(f"{cls.__name__} is not a rosidl generated message class") from None
        cached = tuple(zip(names, slot_types, strict=True))
        _FIELDS_CACHE[cls] = cached
    return cached


class _Layout:
    """Running position in the payload plus the padding ranges met on the way."""

    __slots__ = ("pads", "pos")

    def __init__(self) -> None:
        self.pos = 0
        self.pads: list[tuple[int, int]] = []

    def align(self, alignment: int) -> None:
        aligned = (self.pos + alignment - 1) & ~(alignment - 1)
        if aligned != self.pos:
            self.pads.append((self.pos, aligned))
            self.pos = aligned


def _primitive_size(slot: BasicType) -> int:
    try:
        return _PRIMITIVE_SIZES[slot.typename]
    except KeyError:
        raise CdrError(f"CDR size of primitive type {slot.typename!r} is not supported") from None


def _walk_value(slot: Any, value: Any, layout: _Layout) -> None:
    if isinstance(slot, BasicType):
        size = _primitive_size(slot)
        layout.align(size)
        layout.pos += size
    elif isinstance(slot, AbstractString):
        layout.align(4)
        layout.pos += 4 + len(value.encode("utf-8")) + 1
    elif isinstance(slot, AbstractWString):
        raise CdrError("CDR size of wstring fields is not supported")
    elif isinstance(slot, NamespacedType):
        _walk_message(value, layout)
    elif isinstance(slot, AbstractNestedType):
        if isinstance(slot, AbstractSequence):
            layout.align(4)
            layout.pos += 4
            count = len(value)
        elif isinstance(slot, Array):
            count = slot.size
        else:  # pragma: no cover - rosidl has no other nested kinds
            raise CdrError(f"unsupported nested type {slot!r}")
        if count == 0:
            return
        element = slot.value_type
        if isinstance(element, BasicType):
            size = _primitive_size(element)
            layout.align(size)
            layout.pos += size * count
        else:
            for item in value:
                _walk_value(element, item, layout)
    else:  # pragma: no cover - defensive
        raise CdrError(f"unsupported field type {slot!r}")


def _walk_message(msg: Any, layout: _Layout) -> None:
    for name, slot in _fields(type(msg)):
        _walk_value(slot, getattr(msg, name), layout)


def cdr_size(msg: Any) -> int:
    """Exact length in bytes of ``msg`` serialized as CDR, encapsulation header included."""
    layout = _Layout()
    _walk_message(msg, layout)
    return _ENCAPSULATION_HEADER_SIZE + layout.pos


def _check_encapsulation(raw: bytes) -> None:
    if raw[:2] != _CDR_LE:
        raise CdrError(f"unexpected CDR encapsulation {raw[:4].hex()} (expected little-endian XCDR1 0001)")


def _cut(raw: bytes, layout: _Layout, what: str) -> bytes:
    """``raw`` cut to the walked ``layout``'s length, its padding bytes zeroed."""
    size = _ENCAPSULATION_HEADER_SIZE + layout.pos
    if len(raw) < size:
        raise CdrError(
            f"serialized {what} is {len(raw)} bytes but its CDR layout needs {size}: "
            "the buffer does not have the expected encoding"
        )
    buf = bytearray(raw[:size])
    buf[2:4] = b"\x00\x00"  # encapsulation options: no trailing padding
    for start, end in layout.pads:
        buf[_ENCAPSULATION_HEADER_SIZE + start : _ENCAPSULATION_HEADER_SIZE + end] = bytes(end - start)
    return bytes(buf)


def _exact(msg: Any, raw: bytes) -> bytes:
    _check_encapsulation(raw)
    layout = _Layout()
    _walk_message(msg, layout)
    return _cut(raw, layout, type(msg).__name__)


def serialize_exact(msg: Any) -> bytes:
    """Serialize an rclpy message to CDR with its exact length and zeroed padding.

    Parameters
    ----------
    msg : rosidl message instance
        Any generated ROS 2 message (no ``wstring``/``wchar`` fields).

    Returns
    -------
    bytes
        Encapsulation header + payload, byte-for-byte what a conforming CDR writer produces.

    Raises
    ------
    CdrError
        If the rmw output does not have the expected encoding or size.
    """
    return _exact(msg, bytes(serialize_message(msg)))


def exact_cdr(msg: Any, data: bytes) -> bytes:
    """``data`` (the CDR of ``msg``, e.g. from a ``raw=True`` subscription) cut to its exact length, padding zeroed.

    For a caller that has deserialized ``data`` already; :func:`trim_cdr` deserializes it itself.
    """
    return _exact(msg, bytes(data))


def trim_cdr(data: bytes, msg_type: type) -> bytes:
    """Cut a received CDR buffer (e.g. from a ``raw=True`` subscription) to its exact length.

    The buffer is deserialized with rclpy to learn the sizes of its variable-length fields.
    """
    msg = deserialize_message(data, msg_type)
    return _exact(msg, bytes(data))


_U32 = struct.Struct("<I")


def _string_at(raw: bytes, pos: int) -> tuple[str, int]:
    """The CDR string whose uint32 length (NUL included) is at payload offset ``pos`` (4-aligned) of ``raw``,
    and the payload offset just past its NUL."""
    base = _ENCAPSULATION_HEADER_SIZE
    (length,) = _U32.unpack_from(raw, base + pos)
    if length < 1 or base + pos + 4 + length > len(raw):
        raise struct.error(f"a string of {length} bytes at offset {pos} overruns the buffer")
    return raw[base + pos + 4: base + pos + 3 + length].decode("utf-8"), pos + 4 + length


def starts_with_header_and_string(msg_type: type, name: str) -> bool:
    """Whether the rosidl message type's first two fields are ``std_msgs/Header header`` and ``string <name>``
    (then :func:`string_after_header` reads that string from its CDR)."""
    leading = list(msg_type.get_fields_and_field_types().items())[:2]  # type: ignore[attr-defined]
    return leading == [("header", "std_msgs/Header"), (name, "string")]


def string_after_header(data: bytes) -> str:
    """The string field right after the leading ``std_msgs/Header`` of a message's CDR ``data`` (a recorder's
    ``plan_id``, see :func:`starts_with_header_and_string`), read from the bytes without deserializing.

    The layout: stamp (int32, uint32), frame_id (string), then the string, 4-aligned. Raises CdrError when
    ``data`` does not hold one.
    """
    raw = bytes(data)
    _check_encapsulation(raw)
    try:
        _, end = _string_at(raw, 8)
        return _string_at(raw, (end + 3) & ~3)[0]
    except (struct.error, UnicodeDecodeError) as error:
        raise CdrError(f"no header and string in this CDR ({len(raw)} bytes): {error}") from None


def exact_joint_state(data: bytes) -> tuple[bytes, str]:
    """A sensor_msgs/JointState's CDR ``data`` cut to its exact length, padding zeroed (as :func:`exact_cdr`),
    and its ``header.frame_id``, read from the bytes without deserializing (a recorder's high-rate streams).

    The layout: stamp (int32, uint32), frame_id (string), name (sequence<string>), then position, velocity and
    effort (sequence<double>, elements 8-aligned). Raises CdrError when ``data`` does not hold one.
    """
    raw = bytes(data)
    _check_encapsulation(raw)
    layout = _Layout()
    base = _ENCAPSULATION_HEADER_SIZE
    try:
        frame_id, layout.pos = _string_at(raw, 8)  # after the stamp
        layout.align(4)
        (names,) = _U32.unpack_from(raw, base + layout.pos)
        layout.pos += 4
        for _ in range(names):
            layout.align(4)
            (length,) = _U32.unpack_from(raw, base + layout.pos)
            layout.pos += 4 + length
        for _ in range(3):  # position, velocity, effort
            layout.align(4)
            (count,) = _U32.unpack_from(raw, base + layout.pos)
            layout.pos += 4
            if count:
                layout.align(8)
                layout.pos += 8 * count
    except (struct.error, UnicodeDecodeError) as error:
        raise CdrError(f"not a JointState's CDR ({len(raw)} bytes): {error}") from None
    return _cut(raw, layout, "JointState"), frame_id


def _cdr_string(text: str, pos: int) -> tuple[bytes, int]:
    """A CDR string at payload offset ``pos``: its alignment padding (zeros), uint32 length (NUL included), the
    UTF-8 bytes and the NUL; and the offset past it."""
    pad = -pos % 4
    data = text.encode("utf-8") + b"\x00"
    return bytes(pad) + _U32.pack(len(data)) + data, pos + pad + 4 + len(data)


def stamps_of(times: np.ndarray) -> np.ndarray:
    """A trajectory's times (K,) s as the integer ns (K,) of its JointState stamps (rounded to the nearest ns)."""
    return np.round(np.asarray(times, dtype=float) * 1e9).astype(np.int64)


def joint_state_cdrs(frame_id: str, names: Sequence[str], stamps_ns: np.ndarray, positions: np.ndarray
                     ) -> list[bytes]:
    """The exact CDR (as :func:`serialize_exact` gives it) of one ``sensor_msgs/JointState`` per row: the frame
    ``frame_id``, the joint ``names``, the stamp ``stamps_ns`` (K,) int ns and the positions ``positions``
    (K, len(names)) rad; no velocities or efforts. Built with numpy from one template, for a worker that
    publishes a rollout's K states as serialized messages (rclpy's per-message conversion cost ~10x more).
    """
    stamps = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
    q = np.asarray(positions, dtype="<f8").reshape(len(stamps), len(names))
    if not len(stamps):  # a candidate excluded before its rollout (unreachable, no IK) has no states
        return []
    head = [bytes(8)]  # the stamp, filled per row
    pos = 8
    frame, pos = _cdr_string(frame_id, pos)
    head.append(frame)
    head.append(bytes(-pos % 4) + _U32.pack(len(names)))
    pos += -pos % 4 + 4
    for name in names:
        block, pos = _cdr_string(name, pos)
        head.append(block)
    head.append(bytes(-pos % 4) + _U32.pack(len(names)))  # position count
    pos += -pos % 4 + 4
    if len(names):
        head.append(bytes(-pos % 8))
        pos += -pos % 8
    values_at = pos
    pos += 8 * len(names)
    tail = bytes(-pos % 4) + bytes(8)  # velocity and effort: empty sequences
    template = np.frombuffer(_CDR_LE + b"\x00\x00" + b"".join(head) + bytes(8 * len(names)) + tail, np.uint8)
    rows = np.tile(template, (len(stamps), 1))
    base = _ENCAPSULATION_HEADER_SIZE
    rows[:, base:base + 4] = (stamps // 1_000_000_000).astype("<i4").view(np.uint8).reshape(-1, 4)
    rows[:, base + 4:base + 8] = (stamps % 1_000_000_000).astype("<u4").view(np.uint8).reshape(-1, 4)
    rows[:, base + values_at:base + values_at + 8 * len(names)] = q.view(np.uint8).reshape(len(stamps), 8 * len(names))
    return [row.tobytes() for row in rows]
