"""QoS profiles as rosbag2 (Jazzy, metadata version 9) records them.

rosbag2 stores, per topic, the list of QoS profiles the publishers offered. In the MCAP channel metadata
(key ``offered_qos_profiles``) that list is a YAML *string*; in ``metadata.yaml`` version 9 it is a YAML
*sequence*. Policy values are the rmw short names (``reliable``, ``transient_local``, ``keep_last``, ...).
Version <= 8 bags used the rmw enum integers; :func:`parse_qos_profiles` accepts both.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import yaml

__all__ = [
    "INFINITE_DURATION",
    "QosSpec",
    "dump_qos_profiles",
    "parse_qos_profiles",
    "qos_profile_dicts",
]

#: rmw's ``RMW_DURATION_INFINITE`` as ``{sec, nsec}``: what rosbag2 records for unset deadlines etc.
INFINITE_DURATION: dict[str, int] = {"sec": 9223372036, "nsec": 854775807}

_RELIABILITY = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown", 4: "best_available"}
_DURABILITY = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown", 4: "best_available"}
_HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
_LIVELINESS = {0: "system_default", 1: "automatic", 3: "manual_by_topic", 4: "unknown", 5: "best_available"}


class _NoAliasDumper(yaml.SafeDumper):
    """A safe YAML dumper that never writes anchors/aliases (rosbag2's yaml-cpp reader dislikes them)."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def yaml_dump(data: Any) -> str:
    """Dump ``data`` as block-style YAML without anchors/aliases, keys in insertion order."""
    return yaml.dump(
        data, Dumper=_NoAliasDumper, default_flow_style=False, sort_keys=False, allow_unicode=True
    )


@dataclass(frozen=True)
class QosSpec:
    """The QoS policies that matter for recording and replay.

    Attributes
    ----------
    reliability : str
        ``"reliable"`` or ``"best_effort"`` (rmw short names).
    durability : str
        ``"volatile"`` or ``"transient_local"`` (latched).
    history : str
        ``"keep_last"``, ``"keep_all"`` or ``"unknown"`` (what rosbag2 records from the graph).
    depth : int
        History depth for ``keep_last``.
    """

    reliability: str = "reliable"
    durability: str = "volatile"
    history: str = "keep_last"
    depth: int = 10

    def __post_init__(self) -> None:
        if self.reliability not in set(_RELIABILITY.values()):
            raise ValueError(f"unknown QoS reliability {self.reliability!r}")
        if self.durability not in set(_DURABILITY.values()):
            raise ValueError(f"unknown QoS durability {self.durability!r}")
        if self.history not in set(_HISTORY.values()):
            raise ValueError(f"unknown QoS history {self.history!r}")
        if self.depth < 0:
            raise ValueError(f"QoS depth must be >= 0, got {self.depth}")

    @classmethod
    def latched(cls, depth: int = 1) -> QosSpec:
        """Reliable + transient_local: late subscribers get the last ``depth`` messages."""
        return cls(reliability="reliable", durability="transient_local", history="keep_last", depth=depth)

    @classmethod
    def volatile(cls, depth: int = 10) -> QosSpec:
        """Reliable + volatile, the rclpy default for a publisher."""
        return cls(reliability="reliable", durability="volatile", history="keep_last", depth=depth)

    @property
    def is_latched(self) -> bool:
        """Whether the profile is transient_local (a "latched" topic)."""
        return self.durability == "transient_local"

    def to_dict(self) -> dict[str, Any]:
        """The profile as rosbag2 Jazzy writes it (key order as rosbag2's encoder)."""
        return {
            "history": self.history,
            "depth": self.depth,
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": dict(INFINITE_DURATION),
            "lifespan": dict(INFINITE_DURATION),
            "liveliness": "automatic",
            "liveliness_lease_duration": dict(INFINITE_DURATION),
            "avoid_ros_namespace_conventions": False,
        }

    @classmethod
    def from_dict(cls, item: Mapping[str, Any]) -> QosSpec:
        """Parse one recorded profile (string policy names of v9, or v<=8 integers)."""

        def policy(key: str, table: dict[int, str], default: str) -> str:
            value = item.get(key, default)
            if isinstance(value, bool):
                raise ValueError(f"invalid QoS {key}: {value!r}")
            if isinstance(value, int):
                return table.get(value, "unknown")
            text = str(value).lower()
            return text if text in table.values() else "unknown"

        depth = item.get("depth", 0)
        return cls(
            reliability=policy("reliability", _RELIABILITY, "reliable"),
            durability=policy("durability", _DURABILITY, "volatile"),
            history=policy("history", _HISTORY, "keep_last"),
            depth=int(depth) if isinstance(depth, int) and depth >= 0 else 0,
        )


def qos_profile_dicts(profiles: Iterable[QosSpec]) -> list[dict[str, Any]]:
    """Profiles as the YAML sequence of ``metadata.yaml`` version 9."""
    return [p.to_dict() for p in profiles]


def dump_qos_profiles(profiles: Iterable[QosSpec]) -> str:
    """Profiles as the YAML string stored in the MCAP channel metadata ``offered_qos_profiles``."""
    dicts = qos_profile_dicts(profiles)
    return yaml_dump(dicts) if dicts else ""


def parse_qos_profiles(data: str | list[Any] | None) -> list[QosSpec]:
    """Parse recorded profiles: a YAML string (channel metadata / v<=8) or an already-loaded list (v9).

    Raises
    ------
    ValueError
        If the text is not YAML or not a list of mappings.
    """
    if not data:
        return []
    if isinstance(data, str):
        try:
            loaded = yaml.safe_load(data)
        except yaml.YAMLError as exc:
            raise ValueError(f"offered_qos_profiles is not valid YAML: {exc}") from None
    else:
        loaded = data
    if loaded is None:
        return []
    if not isinstance(loaded, list) or not all(isinstance(x, Mapping) for x in loaded):
        raise ValueError(f"offered_qos_profiles must be a list of mappings, got {type(loaded).__name__}")
    return [QosSpec.from_dict(x) for x in loaded]
