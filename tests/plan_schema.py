"""plan.json's JSON Schema (draft 2020-12) from the source tree, and a validator for the tests of its writers."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jsonschema

SCHEMA_PATH = Path(__file__).resolve().parents[1] / "ros_ws/src/incision_planner/schema/plan.schema.json"


def plan_schema() -> dict[str, Any]:
    return json.loads(SCHEMA_PATH.read_text())


def validate_plan(document: Any) -> None:
    """Raise jsonschema.ValidationError unless ``document`` (parsed plan.json, or a dict as written) is valid."""
    data = json.loads(json.dumps(document, allow_nan=False))  # what the writers write: JSON without NaN
    jsonschema.Draft202012Validator(plan_schema()).validate(data)
