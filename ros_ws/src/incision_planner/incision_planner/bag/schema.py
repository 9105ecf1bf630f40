"""Message definitions and type hashes from the ament index, in rosbag2's MCAP schema layout.

rosbag2 (``rosbag2_storage_mcap``) stores per type a schema whose text is the type's ``.msg`` file followed
by every dependency, recursively, each introduced by a line of 80 ``=`` and then ``MSG: pkg/Type``. The
files are found as ``<prefix>/share/<pkg>/msg/<Type>.msg`` for each prefix of ``AMENT_PREFIX_PATH``; the
``RIHS01_...`` type hash is in the ``<Type>.json`` beside it. When only an ``.idl`` exists, the IDL layout
(``ros2idl``, ``IDL: pkg/msg/Type`` headers) is used instead, as rosbag2 does. A type a bag needs whose package
is not installed (:data:`BUILTIN_DEFINITIONS`: ``tf2_msgs/msg/TFMessage``) takes its ``.msg`` text and hash from
here; an installed package wins.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from .errors import TypeNotFoundError

__all__ = [
    "BUILTIN_DEFINITIONS",
    "MessageSchema",
    "find_interface_file",
    "message_schema",
    "normalize_type_name",
    "type_hash",
]

_SEPARATOR = "=" * 80 + "\n"

#: Built-in field types of the .msg language (not message dependencies).
_PRIMITIVES = frozenset(
    {
        "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
        "int32", "uint32", "int64", "uint64", "string", "wstring",
    }
)
#: Definitions (.msg text, RIHS01 type hash) of the types a plan bag holds whose packages may be absent: Jazzy's
#: tf2_msgs/msg/TFMessage.msg, and the hash rosidl computes for it (tests/test_bag_tf.py checks it against an
#: independent implementation). Their dependencies come from the ament index as usual.
BUILTIN_DEFINITIONS: dict[str, tuple[str, str]] = {
    "tf2_msgs/msg/TFMessage": (
        "geometry_msgs/TransformStamped[] transforms\n",
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    ),
}

_TYPE_NAME = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)/(?:(msg|srv|action)/)?([A-Za-z][A-Za-z0-9_]*)$")
_IDL_INCLUDE = re.compile(r'^#include\s+[<"]([A-Za-z0-9_/]+)\.idl[>"]', re.MULTILINE)


@dataclass(frozen=True)
class MessageSchema:
    """What a bag stores about a message type.

    Attributes
    ----------
    type_name : str
        Canonical name, ``pkg/msg/Type``.
    encoding : str
        MCAP schema encoding: ``"ros2msg"`` or ``"ros2idl"``.
    text : str
        Full definition text (root definition plus every dependency).
    type_hash : str
        ``RIHS01_<sha256>`` from the type's ``.json``; ``""`` when the file is missing.
    """

    type_name: str
    encoding: str
    text: str
    type_hash: str


def normalize_type_name(type_name: str) -> str:
    """Return ``pkg/msg/Type`` for ``pkg/msg/Type`` or ``pkg/Type``.

    Raises
    ------
    ValueError
        If the name does not look like a ROS 2 interface type name.
    """
    match = _TYPE_NAME.match(type_name.strip())
    if not match:
        raise ValueError(f"not a ROS 2 message type name: {type_name!r} (expected 'pkg/msg/Type')")
    pkg, kind, name = match.groups()
    return f"{pkg}/{kind or 'msg'}/{name}"


def _split(type_name: str) -> tuple[str, str, str]:
    pkg, kind, name = normalize_type_name(type_name).split("/")
    return pkg, kind, name


def _prefixes() -> list[Path]:
    return [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]


def find_interface_file(type_name: str, extension: str) -> Path | None:
    """Locate ``<prefix>/share/<pkg>/<kind>/<Type><extension>`` through ``AMENT_PREFIX_PATH``.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type`` or ``pkg/Type``.
    extension : str
        ``".msg"``, ``".idl"`` or ``".json"``.

    Returns
    -------
    Path or None
        The first match in prefix order, or None.
    """
    pkg, kind, name = _split(type_name)
    for prefix in _prefixes():
        candidate = prefix / "share" / pkg / kind / f"{name}{extension}"
        if candidate.is_file():
            return candidate
    return None


def _not_found(type_name: str, what: str) -> TypeNotFoundError:
    prefixes = os.pathsep.join(str(p) for p in _prefixes()) or "<AMENT_PREFIX_PATH is empty>"
    return TypeNotFoundError(f"no {what} for {type_name} under AMENT_PREFIX_PATH={prefixes}")


def type_hash(type_name: str) -> str:
    """The ``RIHS01_...`` hash of a type, from the ``.json`` rosidl installs beside its ``.msg``.

    Returns ``""`` when the ``.json`` is missing (rosbag2 then records an empty hash too).
    """
    canonical = normalize_type_name(type_name)
    path = find_interface_file(canonical, ".json")
    if path is None:
        builtin = BUILTIN_DEFINITIONS.get(canonical)
        return builtin[1] if builtin and find_interface_file(canonical, ".msg") is None else ""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise TypeNotFoundError(f"cannot read type hash file {path}: {exc}") from None
    for entry in data.get("type_hashes", []):
        if entry.get("type_name") == canonical:
            return str(entry.get("hash_string", ""))
    return ""


def _msg_dependencies(text: str, package: str) -> list[str]:
    """``pkg/Type`` names of the message types a .msg file's fields use, sorted (rosbag2's order)."""
    deps: set[str] = set()
    for raw_line in text.splitlines():
        line = raw_line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) < 2:
            continue
        field_type = parts[0].split("[", 1)[0].split("<=", 1)[0]
        if field_type in _PRIMITIVES or not field_type:
            continue
        if "/" in field_type:
            pkg, _kind, name = _split(field_type)
            deps.add(f"{pkg}/{name}")
        elif field_type == "Header":
            deps.add("std_msgs/Header")
        else:
            deps.add(f"{package}/{field_type}")
    return sorted(deps)


def _read(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise TypeNotFoundError(f"cannot read message definition {path}: {exc}") from None


def _full_text(root: str, suffix: str, kind: str, missing: str, dependencies: Callable[[str, str], list[str]],
               *, with_root_header: bool) -> str:
    """The schema text of ``root`` and, depth first, every dependency not yet written, each introduced by the
    separator and ``{kind}: pkg/Type`` (rosbag2's layout); ``missing`` names what a failed lookup lacked."""
    seen: set[str] = {root} if with_root_header else set()

    def append(type_name: str, depth: int) -> str:
        if depth > 50:
            raise TypeNotFoundError(f"dependency recursion too deep resolving {root}")
        path = find_interface_file(type_name, suffix)
        builtin = BUILTIN_DEFINITIONS.get(normalize_type_name(type_name)) if suffix == ".msg" else None
        if path is not None:
            text = _read(path)
        elif builtin is not None:
            text = builtin[0]
        else:
            raise _not_found(type_name, missing)
        result = text
        for dep in dependencies(text, type_name):
            if dep not in seen:
                seen.add(dep)
                result += "\n" + _SEPARATOR + f"{kind}: {dep}\n" + append(dep, depth + 1)
        return result

    return (_SEPARATOR + f"{kind}: {root}\n" if with_root_header else "") + append(root, 0)


def _msg_full_text(root: str) -> str:
    return _full_text(root, ".msg", "MSG", ".msg definition",
                      lambda text, name: _msg_dependencies(text, _split(name)[0]), with_root_header=False)


def _idl_full_text(root: str) -> str:
    return _full_text(root, ".idl", "IDL", ".msg or .idl definition",
                      lambda text, _: sorted(set(_IDL_INCLUDE.findall(text))), with_root_header=True)


@lru_cache(maxsize=256)
def _cached_schema(canonical: str, prefixes: str) -> MessageSchema:  # prefixes: cache key only
    del prefixes
    if find_interface_file(canonical, ".msg") is not None or canonical in BUILTIN_DEFINITIONS:
        encoding, text = "ros2msg", _msg_full_text(canonical)
    elif find_interface_file(canonical, ".idl") is not None:
        encoding, text = "ros2idl", _idl_full_text(canonical)
    else:
        raise _not_found(canonical, ".msg or .idl definition")
    return MessageSchema(canonical, encoding, text, type_hash(canonical))


def message_schema(type_name: str) -> MessageSchema:
    """The schema a bag stores for ``type_name`` (cached per ``AMENT_PREFIX_PATH``).

    Raises
    ------
    TypeNotFoundError
        If the type or one of its dependencies has no definition under ``AMENT_PREFIX_PATH``.
    ValueError
        If ``type_name`` is malformed.
    """
    return _cached_schema(normalize_type_name(type_name), os.environ.get("AMENT_PREFIX_PATH", ""))
