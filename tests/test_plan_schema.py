"""plan.json's format version and JSON Schema: the schema is valid draft 2020-12 and installed with the package,
and the documents of the offline plan (with every study and a refinement) and of ``rescore`` follow it.
The service's answer through ``plan_client`` is checked in tests/graph/test_study_graph.py."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import jsonschema
import pytest
from plan_schema import SCHEMA_PATH, plan_schema, validate_plan

from incision_planner.core.plan_document import FORMAT_VERSION, SCHEMA_FILE, load_plan, plan_to_json, with_studies
from incision_planner.core.scene import builtin_scene
from incision_planner.core.search import plan_scene, run_rollouts
from incision_planner.core.studies.bases import BasePose, run_bases
from incision_planner.core.studies.convergence import run_convergence
from incision_planner.core.studies.uncertainty import PerturbationModel, run_uncertainty
from incision_planner.core.studies.weights import weight_sensitivity

ROOT = Path(__file__).resolve().parent.parent


def test_the_schema_is_draft_2020_12_and_installed_with_the_package() -> None:
    schema = plan_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert SCHEMA_PATH.name == SCHEMA_FILE
    assert f'"schema/{SCHEMA_FILE}"' in (ROOT / "ros_ws/src/incision_planner/setup.py").read_text()
    installed = ROOT / "ros_ws/install/incision_planner/share/incision_planner" / SCHEMA_FILE
    if installed.exists():  # after `make setup`
        assert json.loads(installed.read_text()) == schema


@pytest.fixture(scope="module")
def studied_plan():
    """A 2 x 2 grid of the built-in scene, 40 steps, with the four studies, as incision-plan writes them."""
    scene = builtin_scene()
    grid = replace(scene.grid, i_range=(2, 3), j_range=(3, 4))
    scene = replace(scene.with_candidates(grid.candidates(), grid), settings=replace(scene.settings, steps=40))
    plan = plan_scene(scene, processes=1)

    def run(jobs):
        return run_rollouts(jobs, processes=1)

    model = PerturbationModel.clinical(draws=2, rot_sigma_deg=3.0, trans_sigma_mm=0.9, seed=1)
    studies = {"uncertainty": run_uncertainty(scene, plan, model, run=run).to_json(),
               "weight_sensitivity": [i.to_json() for i in weight_sensitivity(plan.candidates, plan.weights,
                                                                              (0.1, 10.0))],
               "bases": run_bases(scene, (BasePose(), BasePose(origin=(3.0, 0.0, 0.0), yaw=0.5)), run=run).to_json(),
               "convergence": run_convergence(scene, plan, run=run, limit=2).to_json()}
    return plan, with_studies(plan_to_json(plan), **studies)


def test_the_offline_plan_with_its_studies_follows_the_schema(studied_plan) -> None:
    plan, document = studied_plan
    assert document["format_version"] == FORMAT_VERSION == "2.0"
    validate_plan(document)
    validate_plan(plan_to_json(plan))  # without studies
    model = document["uncertainty"]["model"]
    # the SI keys are added, the clinical ones kept as the user gave them
    assert (model["rot_sigma_deg"], model["trans_sigma_mm"]) == (3.0, 0.9)
    assert model["rot_sigma_rad"] == math.radians(3.0) and model["trans_sigma_m"] == 0.9 * 1e-3
    assert model["forbidden_shift_sigma_m"] == model["tumour_shift_sigma_m"] == 0.0


def test_a_document_off_the_schema_fails(studied_plan) -> None:
    _, document = studied_plan
    for broken in ({**document, "format_version": "1.0"}, {k: v for k, v in document.items() if k != "format_version"},
                   {**document, "optimal": {**document["optimal"], "point": [0.0, 1.0]}},
                   {**document, "typo_key": 1}):
        with pytest.raises(jsonschema.ValidationError):
            validate_plan(broken)


def test_load_plan_reads_1x_and_2x_and_refuses_a_later_major() -> None:
    row = {"candidate_id": 0, "index": [0, 0], "point": [0, 0, 0], "feasible": False, "reason": "unreachable",
           "F": None}
    assert load_plan({"candidates": [row]})["optimal"] is None  # 1.x: no format_version
    assert load_plan({"format_version": "2.0", "candidates": [row]})["format_version"] == "2.0"
    with pytest.raises(ValueError, match=r"^plan: 'format_version': '3\.0'"):
        load_plan({"format_version": "3.0", "candidates": [row]})


def test_the_cli_writes_a_valid_refined_plan(tmp_path: Path) -> None:
    """``incision-plan --json`` (main() in-process): format_version and the refinement section are in the schema."""
    from incision_planner.apps.plan import main

    out = tmp_path / "plan.json"
    assert main(["--steps", "20", "--grid=-0.29,-0.0944,0.75:0.01:1-2:1-2", "--processes", "1", "--refine", "1",
                 "--quiet", "--json", str(out)]) == 0
    document = json.loads(out.read_text())
    assert "refinement" in document
    validate_plan(document)
