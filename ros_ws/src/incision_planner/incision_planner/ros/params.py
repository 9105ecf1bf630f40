"""ROS parameters declared from a frozen dataclass: one place per node declares, describes and validates them.

Each field of a node's config dataclass is a ROS parameter with the field's default (tuples become arrays) and a
descriptor from its :class:`..planning.parameters.ParamInfo` (description and unit, range, read only unless it
applies at run time). A bad value at start-up raises :class:`ParameterError` (one line: ``spin_node`` exits 2);
a set at run time the config rejects is refused with its reason (:func:`watch_parameters`).
``python -m incision_planner.ros.parameter_table --markdown`` prints every node's (the README's table).
"""

from __future__ import annotations

import dataclasses
import sys
import typing
from collections.abc import Callable
from typing import Any, TypeVar

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..planning.parameters import ParamInfo, info

ConfigT = TypeVar("ConfigT")
LoadedT = TypeVar("LoadedT")

_INT_MIN, _INT_MAX = -(2**63), 2**63 - 1
#: rclpy's own parameter of every node, described here too (rclpy declares it without a description)
USE_SIM_TIME = ParamInfo("use the /clock topic's time instead of the system clock", runtime=True)


class ParameterError(ValueError):
    """A parameter value a node cannot start with; ``str()`` is one line naming the node and the parameter."""


def default_of(field: dataclasses.Field[Any]) -> Any:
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


def describe(name: str, kind: type, meaning: ParamInfo) -> ParameterDescriptor:
    """The descriptor of parameter ``name`` of Python type ``kind``: description (unit in brackets), range,
    read only unless it applies at run time."""
    unit = f" [{meaning.unit}]" if meaning.unit else ""
    descriptor = ParameterDescriptor(name=name, description=meaning.description + unit,
                                     read_only=not meaning.runtime)
    if meaning.low is not None or meaning.high is not None:
        if kind is int:
            descriptor.integer_range = [IntegerRange(
                from_value=_INT_MIN if meaning.low is None else int(meaning.low),
                to_value=_INT_MAX if meaning.high is None else int(meaning.high), step=0)]
        elif kind is float:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=-sys.float_info.max if meaning.low is None else float(meaning.low),
                to_value=sys.float_info.max if meaning.high is None else float(meaning.high), step=0.0)]
    return descriptor


def declare_described(node: Node, name: str, default: Any, meaning: ParamInfo) -> Any:
    """Declare one parameter with its descriptor; its value (a start-up value out of range: ParameterError)."""
    try:
        return node.declare_parameter(name, _ros_value(default), describe(name, type(default), meaning)).value
    except ParameterException as error:
        raise ParameterError(f"{node.get_name()} parameters: {name}: {error}") from error


def declare_parameters(node: Node, config_type: type[ConfigT], prefix: str = "") -> ConfigT:
    """Declare every field of ``config_type`` as a described parameter of ``node`` and build the config.

    Raises
    ------
    ParameterError
        Naming the parameter, when a value has the wrong type, is out of range, or the config rejects it.
    """
    if node.has_parameter("use_sim_time"):  # rclpy's, declared without a description
        descriptor = describe("use_sim_time", bool, USE_SIM_TIME)
        descriptor.type = ParameterType.PARAMETER_BOOL
        node.set_descriptor("use_sim_time", descriptor)
    hints = typing.get_type_hints(config_type)
    values: dict[str, Any] = {}
    for field in dataclasses.fields(config_type):  # type: ignore[arg-type]
        default = default_of(field)
        value = declare_described(node, prefix + field.name, default, info(field))
        if isinstance(default, tuple):
            value = tuple(float(v) if isinstance(default[0] if default else 0.0, float) else v for v in value)
        elif hints.get(field.name) is float and isinstance(value, int):
            value = float(value)
        values[field.name] = value
    try:
        return config_type(**values)
    except (TypeError, ValueError) as error:
        raise ParameterError(f"{node.get_name()} parameters: {error}") from error


def loaded_from(node: Node, name: str, value: str, load: Callable[[str], LoadedT]) -> LoadedT:
    """``load(value)`` for a parameter that names a file (e.g. the planner's ``scene_file``); a file that cannot
    be read or is invalid raises :class:`ParameterError` naming the node, the parameter, the file and the
    reason (one line at start-up, no traceback)."""
    try:
        return load(value)
    except (OSError, ValueError, KeyError, TypeError) as error:  # a missing file, bad JSON, a missing field
        reason = f"missing field {error}" if isinstance(error, KeyError) else str(error)
        raise ParameterError(f"{node.get_name()} parameters: {name} {value!r}: {reason}") from error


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


def watch_parameters(node: Node, config: Callable[[], ConfigT], apply: Callable[[ConfigT], None]) -> None:
    """Sets at run time of the fields of ``config()``: refused with the config's reason when it rejects them
    (rclpy refuses read-only and out-of-range ones itself), else ``apply(new config)`` once they are set."""
    def mine(parameters: list[Parameter]) -> dict[str, Any]:
        names = {f.name for f in dataclasses.fields(config())}  # type: ignore[arg-type]
        return {p.name: p.value for p in parameters if p.name in names}

    def check(parameters: list[Parameter]) -> SetParametersResult:
        try:
            config_with(config(), mine(parameters))
        except (TypeError, ValueError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def after(parameters: list[Parameter]) -> None:
        changed = mine(parameters)
        if changed:
            apply(config_with(config(), changed))
            node.get_logger().info(f"parameters set: {changed}")

    node.add_on_set_parameters_callback(check)
    node.add_post_set_parameters_callback(after)
