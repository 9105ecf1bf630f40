"""What a node parameter means, without ROS: its description, unit, range, and whether it changes at run time.

A config dataclass field made with :func:`param` carries them as field metadata; ros/params.py declares each
field as a ROS parameter whose descriptor says them, and lists every node's parameters in one table (README).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

__all__ = ["ParamInfo", "info", "param"]


@dataclass(frozen=True)
class ParamInfo:
    """description : what the parameter does.  unit : of its value ("" for none: a count, a name, a flag).
    low, high : the inclusive range of a number (None: unbounded on that side).
    runtime : a set at run time is applied (else the parameter is read only: read once, at start-up)."""

    description: str
    unit: str = ""
    low: float | None = None
    high: float | None = None
    runtime: bool = False


def param(default: Any, description: str, unit: str = "", low: float | None = None, high: float | None = None,
          runtime: bool = False) -> Any:
    """A config dataclass field with this default and :class:`ParamInfo`."""
    return dataclasses.field(default=default, metadata={"param": ParamInfo(description, unit, low, high, runtime)})


def info(field: dataclasses.Field[Any]) -> ParamInfo:
    """A field's :class:`ParamInfo` (a field made without :func:`param`: its name as description, read only)."""
    found = field.metadata.get("param")
    return found if isinstance(found, ParamInfo) else ParamInfo(field.name)
