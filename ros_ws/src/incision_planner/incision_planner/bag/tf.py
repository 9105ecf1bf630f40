"""A bag's ``/tf`` and ``/tf_static`` from a URDF and joint trajectories: what ``robot_state_publisher`` would
publish, computed in process, as exact ``tf2_msgs/msg/TFMessage`` CDR (a sequence of
``geometry_msgs/TransformStamped``). No ROS import: tf2_msgs need not be installed.

A joint's transform, parent link -> child link, is its URDF origin (xyz, then rpy = R_z(yaw) R_y(pitch)
R_x(roll)) followed by its motion: a rotation by q about ``axis`` (revolute, continuous) or a translation by q
along it (prismatic). Quaternions are (x, y, z, w).
"""

from __future__ import annotations

import struct
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["JointTree", "UrdfJoint", "tf_message_cdrs"]

_MOVING = ("revolute", "continuous", "prismatic")
_U32 = struct.Struct("<I")


@dataclass(frozen=True)
class UrdfJoint:
    """One URDF joint: name, kind (``revolute``, ``fixed``, ...), parent and child link, origin translation (3,)
    m and rotation quaternion (4,) (x, y, z, w), unit axis (3,) in the joint frame."""

    name: str
    kind: str
    parent: str
    child: str
    translation: np.ndarray
    rotation: np.ndarray
    axis: np.ndarray


def _floats(text: str | None, default: tuple[float, ...], what: str) -> np.ndarray:
    if text is None:
        return np.array(default, dtype=float)
    try:
        values = np.array([float(v) for v in text.split()], dtype=float)
    except ValueError:
        raise ValueError(f"robot_description: {what} {text!r} is not {len(default)} numbers") from None
    if values.shape != (len(default),) or not np.all(np.isfinite(values)):
        raise ValueError(f"robot_description: {what} {text!r} is not {len(default)} finite numbers")
    return values


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a b of quaternions (..., 4) (x, y, z, w), broadcast."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Quaternions (K, 4) of rotations by ``angle`` (K,) rad about the unit ``axis`` (3,)."""
    half = 0.5 * np.asarray(angle, dtype=float)
    return np.concatenate([np.sin(half)[:, None] * axis[None, :], np.cos(half)[:, None]], axis=1)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The vectors v (..., 3) rotated by the unit quaternions q (..., 4), broadcast."""
    u, w = q[..., :3], q[..., 3:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def _rpy_quaternion(rpy: np.ndarray) -> np.ndarray:
    roll, pitch, yaw = rpy
    qx = _axis_angle(np.array([1.0, 0.0, 0.0]), np.array([roll]))[0]
    qy = _axis_angle(np.array([0.0, 1.0, 0.0]), np.array([pitch]))[0]
    qz = _axis_angle(np.array([0.0, 0.0, 1.0]), np.array([yaw]))[0]
    return quaternion_multiply(quaternion_multiply(qz, qy), qx)


class JointTree:
    """The joints of a URDF (``robot_description``), for the transforms of its links.

    Raises ValueError (naming the field) when the text is not a URDF or a joint lacks its parent, child or a
    valid origin / axis.
    """

    def __init__(self, joints: Sequence[UrdfJoint]) -> None:
        self.joints = tuple(joints)
        self.moving = tuple(j for j in self.joints if j.kind in _MOVING)
        self.fixed = tuple(j for j in self.joints if j.kind == "fixed")

    @classmethod
    def from_urdf(cls, text: str) -> JointTree:
        try:
            root = ET.fromstring(text)
        except ET.ParseError as error:
            raise ValueError(f"robot_description: not XML ({error})") from None
        if root.tag != "robot":
            raise ValueError(f"robot_description: the root element is <{root.tag}>, not <robot>")
        joints = []
        for element in root.findall("joint"):
            name, kind = element.get("name", ""), element.get("type", "")
            parent, child = element.find("parent"), element.find("child")
            if parent is None or child is None or not parent.get("link") or not child.get("link"):
                raise ValueError(f"robot_description: joint {name!r} lacks its parent or child link")
            origin = element.find("origin")
            xyz = _floats(None if origin is None else origin.get("xyz"), (0.0, 0.0, 0.0), f"joint {name!r} origin xyz")
            rpy = _floats(None if origin is None else origin.get("rpy"), (0.0, 0.0, 0.0), f"joint {name!r} origin rpy")
            axis_element = element.find("axis")
            axis = _floats(None if axis_element is None else axis_element.get("xyz"), (1.0, 0.0, 0.0),
                           f"joint {name!r} axis")
            norm = float(np.linalg.norm(axis))
            if kind in _MOVING and norm == 0.0:
                raise ValueError(f"robot_description: joint {name!r} has a zero axis")
            joints.append(UrdfJoint(name, kind, str(parent.get("link")), str(child.get("link")), xyz,
                                    _rpy_quaternion(rpy), axis / norm if norm else axis))
        return cls(joints)

    def moving_transforms(self, names: Sequence[str], positions: np.ndarray
                          ) -> tuple[tuple[UrdfJoint, ...], np.ndarray, np.ndarray]:
        """The transforms of the moving joints that ``names`` gives positions for (the others are not published,
        as robot_state_publisher does), for each row of ``positions`` (K, len(names)) rad or m.

        Returns (joints, translations (K, J, 3) m, rotations (K, J, 4)), joints in URDF order."""
        q = np.asarray(positions, dtype=float).reshape(-1, len(names))
        column = {name: i for i, name in enumerate(names)}
        joints = tuple(j for j in self.moving if j.name in column)
        translations = np.empty((len(q), len(joints), 3))
        rotations = np.empty((len(q), len(joints), 4))
        for k, joint in enumerate(joints):
            value = q[:, column[joint.name]]
            if joint.kind == "prismatic":
                translations[:, k] = joint.translation + rotate(joint.rotation, value[:, None] * joint.axis)
                rotations[:, k] = joint.rotation
            else:
                translations[:, k] = joint.translation
                rotations[:, k] = quaternion_multiply(joint.rotation, _axis_angle(joint.axis, value))
        return joints, translations, rotations

    def fixed_transforms(self) -> tuple[tuple[UrdfJoint, ...], np.ndarray, np.ndarray]:
        """The fixed joints' transforms: (joints, translations (1, J, 3) m, rotations (1, J, 4))."""
        translations = np.array([[j.translation for j in self.fixed]]).reshape(1, len(self.fixed), 3)
        rotations = np.array([[j.rotation for j in self.fixed]]).reshape(1, len(self.fixed), 4)
        return self.fixed, translations, rotations


def _cdr_string(text: str, pos: int) -> tuple[bytes, int]:
    """A CDR string at payload offset ``pos``: alignment padding, uint32 length (NUL included), UTF-8, NUL."""
    pad = -pos % 4
    data = text.encode("utf-8") + b"\x00"
    return bytes(pad) + _U32.pack(len(data)) + data, pos + pad + 4 + len(data)


def tf_message_cdrs(joints: Sequence[UrdfJoint], stamps_ns: np.ndarray, translations: np.ndarray,
                    rotations: np.ndarray) -> list[bytes]:
    """One ``tf2_msgs/msg/TFMessage`` CDR per row (exact length, zero padding, XCDR1 little endian): the
    transforms parent -> child of ``joints``, each stamped ``stamps_ns`` (K,) int ns, from ``translations``
    (K, J, 3) m and ``rotations`` (K, J, 4) (x, y, z, w). Built from one template with numpy."""
    stamps = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
    if not len(stamps):
        return []
    pos, parts, stamp_at, values_at = 4, [_U32.pack(len(joints))], [], []
    for joint in joints:
        parts.append(bytes(-pos % 4))
        pos += -pos % 4
        stamp_at.append(pos)
        parts.append(bytes(8))
        pos += 8
        for name in (joint.parent, joint.child):
            block, pos = _cdr_string(name, pos)
            parts.append(block)
        parts.append(bytes(-pos % 8))
        pos += -pos % 8
        values_at.append(pos)
        parts.append(bytes(56))
        pos += 56
    template = np.frombuffer(b"\x00\x01\x00\x00" + b"".join(parts), np.uint8)
    rows = np.tile(template, (len(stamps), 1))
    sec = (stamps // 1_000_000_000).astype("<i4").view(np.uint8).reshape(-1, 4)
    nsec = (stamps % 1_000_000_000).astype("<u4").view(np.uint8).reshape(-1, 4)
    values = np.concatenate([translations, rotations], axis=2).astype("<f8")  # (K, J, 7)
    for k, (at, where) in enumerate(zip(stamp_at, values_at, strict=True)):
        rows[:, 4 + at:8 + at], rows[:, 8 + at:12 + at] = sec, nsec
        rows[:, 4 + where:4 + where + 56] = values[:, k].view(np.uint8).reshape(len(stamps), 56)
    return [row.tobytes() for row in rows]
