"""The README's parameters table is the one the nodes' descriptors give (ros/parameter_table.py)."""

from __future__ import annotations

import re
from pathlib import Path

from incision_planner.planning.config import PlannerSettings
from incision_planner.ros.parameter_table import markdown_table, node_parameters

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_readme_table_is_the_generated_one() -> None:
    text = README.read_text()
    found = re.search(r"<!-- parameters:begin -->\n(.*?)<!-- parameters:end -->", text, re.DOTALL)
    assert found, "README.md: no parameters table between its markers"
    assert found.group(1) == markdown_table(), "regenerate: python -m incision_planner.ros.parameter_table --markdown"


def test_every_parameter_is_described_and_every_planner_setting_listed() -> None:
    rows = list(node_parameters())
    assert all(meaning.description for *_, meaning in rows)
    planner = {name for node, name, *_ in rows if node == "planner"}
    assert planner == set(PlannerSettings.__dataclass_fields__)
