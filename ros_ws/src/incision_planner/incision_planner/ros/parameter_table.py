"""Every node's ROS parameters in one table, from their descriptors' sources (the config dataclasses' fields and
the scorer's weights): ``python -m incision_planner.ros.parameter_table --markdown`` prints the README's table.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Iterator
from typing import Any

from ..core.metrics import weight_defaults
from ..planning.parameters import ParamInfo, info
from .params import USE_SIM_TIME, default_of
from .planner_node import PlannerConfig
from .recording.node import RecorderConfig
from .scene_publisher_node import ScenePublisherConfig
from .scorer_node import ScorerConfig, weight_info
from .simulator_node import SimulatorConfig


def node_parameters() -> Iterator[tuple[str, str, str, Any, ParamInfo]]:
    """Every node's parameters: (node, name, type, default, meaning), in the README's order."""
    configs: tuple[tuple[str, Any], ...] = (("planner", PlannerConfig), ("simulator", SimulatorConfig),
                                            ("scorer", ScorerConfig), ("planner_recorder", RecorderConfig),
                                            ("scene_publisher", ScenePublisherConfig))
    for node, config_type in configs:
        for field in dataclasses.fields(config_type):
            default = default_of(field)
            yield node, field.name, type(default).__name__, default, info(field)
        if node == "scorer":
            for name, default in weight_defaults().items():
                yield node, name, "float", default, weight_info(name)
    yield "every node", "use_sim_time", "bool", False, USE_SIM_TIME


def _range(meaning: ParamInfo) -> str:
    unit = f" {meaning.unit}" if meaning.unit else ""
    if meaning.low is None and meaning.high is None:
        return meaning.unit
    if meaning.high is None:
        return f">= {meaning.low:g}{unit}"
    if meaning.low is None:
        return f"<= {meaning.high:g}{unit}"
    return f"[{meaning.low:g}, {meaning.high:g}]{unit}"


def markdown_table() -> str:
    """The parameters table of the README (generated: ``--markdown``)."""
    lines = ["| node | parameter | type | default | unit / range | read only | description |",
             "|---|---|---|---|---|---|---|"]
    for node, name, kind, default, meaning in node_parameters():
        shown = f'"{default}"' if isinstance(default, str) else str(default).lower() if isinstance(default, bool) \
            else f"{default}"
        lines.append(f"| {node} | `{name}` | {kind} | `{shown}` | {_range(meaning)} | "
                     f"{'no' if meaning.runtime else 'yes'} | {meaning.description.replace('|', chr(92) + '|')} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="The nodes' ROS parameters.")
    parser.add_argument("--markdown", action="store_true", help="print the README's parameters table")
    parser.parse_args(argv)
    print(markdown_table(), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
