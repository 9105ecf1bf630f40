"""ROS parameters declared from a frozen dataclass: one place per node declares, reads and validates them.

Each field of the node's config dataclass is a ROS parameter with the field's default (tuples become
arrays). The dataclass's ``__post_init__`` validates; an invalid value fails the node's start-up with a
message naming the parameter.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, TypeVar

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

ConfigT = TypeVar("ConfigT")


def _default(field: dataclasses.Field[Any]) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    raise TypeError(f"parameter {field.name}: the config field needs a default")


def _ros_value(value: Any) -> Any:
    """ROS parameter values: tuples become lists (float arrays stay float, even if written as ints)."""
    if isinstance(value, tuple):
        if value and all(isinstance(v, float) for v in value):
            return [float(v) for v in value]
        return list(value)
    return value


def declare_parameters(node: Node, config_type: type[ConfigT], prefix: str = "") -> ConfigT:
    """Declare every field of ``config_type`` as a parameter of ``node`` and build the config from them.

    Raises
    ------
    ValueError
        Naming the parameter, when a value has the wrong type or the config's validation rejects it.
    """
    hints = typing.get_type_hints(config_type)
    values: dict[str, Any] = {}
    for field in dataclasses.fields(config_type):  # type: ignore[arg-type]
        default = _default(field)
        name = prefix + field.name
        descriptor = ParameterDescriptor(description=str(field.metadata.get("doc", "")))
        value = node.declare_parameter(name, _ros_value(default), descriptor).value
        if isinstance(default, tuple):
            value = tuple(float(v) if isinstance(default[0] if default else 0.0, float) else v for v in value)
        elif hints.get(field.name) is float and isinstance(value, int):
            value = float(value)
        values[field.name] = value
    try:
        return config_type(**values)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{node.get_name()} parameters: {error}") from error


def config_with(config: ConfigT, overrides: dict[str, Any]) -> ConfigT:
    """A copy of ``config`` with some fields replaced (validated again); for parameter-change callbacks."""
    current = dataclasses.asdict(config)  # type: ignore[call-overload]
    for key, value in overrides.items():
        if key not in current:
            raise ValueError(f"parameter {key}: unknown")
        default = current[key]
        if isinstance(default, tuple):
            value = tuple(value)
        elif isinstance(default, float) and isinstance(value, int):
            value = float(value)
        current[key] = value
    return type(config)(**current)
