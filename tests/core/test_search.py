"""Candidate search: ranking, exclusion bookkeeping, re-scoring without simulation, the plan.json schema, CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from incision_planner.core.metrics import CostWeights, cost_terms
from incision_planner.core.model import CandidateGrid, Candidates, Outcome
from incision_planner.core.plan_document import plan_to_json
from incision_planner.core.scene import builtin_scene, settings_from_json, settings_to_json
from incision_planner.core.search import plan_scene, rank, rescore, run_rollouts

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def small_plan():
    """Four candidates of the paper's grid plus one out of reach, over the first 200 steps of the path."""
    scene = builtin_scene()
    grid = scene.candidates
    points = np.vstack([grid.points[[0, 13, 28, 59]], [[2.5, 0.0, 0.5]]])
    scene = replace(scene.with_candidates(Candidates.from_points(points)),
                    settings=replace(scene.settings, steps=200))
    return scene, plan_scene(scene)


def test_worker_processes_run_each_job_on_its_own_scene(small_plan) -> None:
    """Jobs over two scenes (two step counts) on 2 worker processes: each result is its job's (same point,
    same steps as that scene's settings say, same outcome) and in job order, as in this process."""
    scene, _ = small_plan
    short = replace(scene, settings=replace(scene.settings, steps=7))
    points = scene.candidates.points
    jobs = [(scene if k % 2 else short, points[k]) for k in range(len(points))]
    jobs.append((short, points[1]))
    here = run_rollouts(jobs, processes=1)
    there = run_rollouts(jobs, processes=2)
    assert len(there) == len(jobs)
    for (job_scene, point), a, b in zip(jobs, here, there, strict=True):
        np.testing.assert_array_equal(b.point, point)
        assert b.outcome is a.outcome
        assert b.steps_done == a.steps_done
        if b.feasible:
            assert b.steps_done == job_scene.settings.steps
        np.testing.assert_array_equal(b.joint_positions, a.joint_positions)


def test_every_candidate_is_reported_with_its_outcome(small_plan) -> None:
    _, plan = small_plan
    assert len(plan.candidates) == 5
    assert [r.candidate_id for r in plan.candidates] == list(range(5))
    far = plan.candidates[4]
    assert far.outcome is Outcome.UNREACHABLE and far.cost is None and "reach" in far.reason_text
    assert plan.exclusion_counts() == {"unreachable": 1}
    for record in plan.candidates[:4]:
        assert record.feasible and record.steps_done == 200
        c = record.cost
        assert c.f == pytest.approx(c.f_f + c.f_delta + c.f_kappa, rel=1e-15)


def test_optimum_is_the_least_F_among_feasible(small_plan) -> None:
    _, plan = small_plan
    feasible = [r for r in plan.candidates if r.feasible]
    best = min(feasible, key=lambda r: r.cost.f)
    assert plan.optimal_id == best.candidate_id


def test_rescoring_uses_the_stored_sets(small_plan) -> None:
    """New weights: every F equals eq 26 recomputed from the same sets; nothing is simulated again."""
    _, plan = small_plan
    weights = CostWeights(w_x=1e-6, w_tau=1e-6, w_a=1e-6, w_delta=1.0)  # make F_f dominate if non-zero
    again = rescore(plan, weights)
    for before, after in zip(plan.candidates, again.candidates, strict=True):
        assert after.sets is before.sets
        if before.feasible:
            expected = cost_terms(before.sets, weights)
            assert after.cost.f == expected.f and after.cost.f_kappa == before.cost.f_kappa
    assert again.optimal_id == rank(again.candidates)


def test_rank_ignores_excluded_and_breaks_ties_by_order(small_plan) -> None:
    _, plan = small_plan
    records = list(plan.candidates)
    tie = records[2].cost
    records[1] = replace(records[1], cost=tie)  # candidates 1 and 2 tie on the least F
    records[0] = replace(records[0], cost=replace(tie, f=tie.f * 2))
    records[3] = replace(records[3], cost=replace(tie, f=tie.f * 3))
    assert rank(records) == 1
    records[1] = replace(records[1], outcome=Outcome.VIOLATES_FORBIDDEN_REGION, cost=None)
    assert rank(records) == 2
    assert rank([]) is None


def test_plan_json_schema(small_plan) -> None:
    _, plan = small_plan
    data = json.loads(json.dumps(plan_to_json(plan)))  # must be valid JSON (no NaN)
    assert set(data["optimal"]) >= {"index", "point", "F", "F_f", "F_delta", "F_kappa"}
    keys = {"index", "point", "feasible", "reason", "F", "F_f", "F_delta", "F_kappa", "kappa_max", "kappa_mean",
            "max_rcm_error_m", "max_tip_error_m"}
    for row in data["candidates"]:
        assert keys <= set(row)
    assert data["candidates"][4]["reason"] == "unreachable" and data["candidates"][4]["F"] is None
    assert data["candidates"][0]["reason"] == "feasible"
    assert "settings" in data and data["settings"]["steps"] == 200


def test_settings_round_trip_through_json() -> None:
    scene = builtin_scene()
    settings, weights = settings_from_json(json.loads(json.dumps(settings_to_json(scene.settings, scene.weights))))
    assert settings == scene.settings and weights == scene.weights


def test_grid_spec_generalises_eq_28() -> None:
    grid = CandidateGrid(origin=(0.0, 0.0, 0.0), axis_1=(1.0, 0.0, 0.0), axis_2=(0.0, 0.0, 1.0), step=0.002,
                         i_range=(-2, 2), j_range=(0, 1)).candidates()
    assert len(grid) == 10
    np.testing.assert_allclose(grid.points[0], [-0.004, 0.0, 0.0])
    np.testing.assert_allclose(grid.points[-1], [0.004, 0.0, 0.002])
    with pytest.raises(ValueError, match=r"grid\.step"):
        CandidateGrid(step=0.0)
    with pytest.raises(ValueError, match=r"grid\.i_range"):
        CandidateGrid(i_range=(3, 1))


@pytest.mark.graph
def test_cli_writes_the_table_and_json(tmp_path: Path) -> None:
    out = tmp_path / "plan.json"
    result = subprocess.run(
        [sys.executable, "-m", "incision_planner.cli", "--steps", "20", "--grid=-0.29,-0.0944,0.75:0.01:1-2:1-2",
         "--processes", "1", "--json", str(out)],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
        env={"PYTHONPATH": str(ROOT / "ros_ws/src/incision_planner"), "PATH": "/usr/bin:/bin"},
    )
    assert result.returncode == 0, result.stderr
    assert "optimal incision" in result.stdout and "rollouts: 4/4 (100 %)" in result.stderr  # no bar: no TTY
    data = json.loads(out.read_text())
    assert len(data["candidates"]) == 4 and data["settings"]["steps"] == 20
    marked = [line for line in result.stdout.splitlines() if line.startswith("*")]
    assert len(marked) == 1 and str(data["optimal"]["index"]) in marked[0]
    assert math.isfinite(data["optimal"]["F"])
