"""A call's intake without ROS (planning/intake.py): the request's bounds, its grid, its studies' size, its bag
directory, and the plan call it makes; the planner's settings (planning/config.py) and the study driver's
bookkeeping (planning/study_driver.py). Expected values come from the bounds and the grid's formula."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_session import Plan

from incision_planner.core.metrics import CostWeights
from incision_planner.core.model import CandidateGrid, Candidates
from incision_planner.core.scene import builtin_scene
from incision_planner.core.studies.bases import BasePose
from incision_planner.core.studies.uncertainty import PerturbationModel
from incision_planner.planning.bounds import PLAN_SCENES, RequestBounds, RequestError
from incision_planner.planning.config import PlannerSettings
from incision_planner.planning.intake import (
    IntakeRules,
    PlanRequest,
    check_candidates,
    checked_request,
    grid_candidates,
)
from incision_planner.planning.recording import BagDirError
from incision_planner.planning.session import PlanVerdict, Verdict
from incision_planner.planning.study_driver import StudyDriver, StudySpec


def seven() -> Candidates:
    return Candidates.from_points(np.arange(21, dtype=float).reshape(7, 3) * 0.01)


def rules(tmp_path: Path, **bounds: int) -> IntakeRules:
    return IntakeRules(bounds=RequestBounds(**bounds), bag_root=str(tmp_path))


def test_candidate_count_is_refused_beyond_max_candidates() -> None:
    check_candidates("request.candidates", 5, RequestBounds(max_candidates=5))
    with pytest.raises(RequestError, match=r"^request\.candidates: 6 candidates, more than max_candidates = 5$"):
        check_candidates("request.candidates", 6, RequestBounds(max_candidates=5))


def test_grid_candidates_follow_the_grid_formula() -> None:
    # i in [-2, 2] (5 values), j in [0, 3] (4 values): 20 candidates, i outer
    grid = CandidateGrid(origin=(0.1, 0.2, 0.3), axis_1=(1.0, 0.0, 0.0), axis_2=(0.0, 0.0, 1.0), step=0.02,
                         i_range=(-2, 2), j_range=(0, 3))
    candidates = grid_candidates(grid, RequestBounds(max_candidates=20))
    assert len(candidates) == 20
    assert tuple(candidates.indices[0]) == (-2, 0) and tuple(candidates.indices[-1]) == (2, 3)
    # p(2, 3) = origin + 0.02 * (2 * x + 3 * z)
    np.testing.assert_allclose(candidates.points[-1], [0.1 + 0.04, 0.2, 0.3 + 0.06], rtol=0, atol=1e-15)
    with pytest.raises(RequestError, match=r"^request\.grid: 20 candidates, more than max_candidates = 19$"):
        grid_candidates(grid, RequestBounds(max_candidates=19))


def test_an_int32_grid_is_refused_before_anything_is_made() -> None:
    lo, hi = -(2**31), 2**31 - 1  # 2**32 values on each axis: 2**64 candidates
    grid = CandidateGrid(i_range=(lo, hi), j_range=(lo, hi))
    with pytest.raises(RequestError, match=f"request.grid: {2**64} candidates"):
        grid_candidates(grid, RequestBounds())


def test_study_rollouts_are_bounded_for_the_plans_candidates(tmp_path: Path) -> None:
    model = PerturbationModel(draws=10, trans_sigma_m=1e-3)
    # every candidate: 10 draws x 7 candidates = 70 rollouts
    with pytest.raises(RequestError, match=r"^request\.uncertainty_draws: 70 study rollouts, more than "
                                           r"max_study_draws = 69$"):
        checked_request(rules(tmp_path, max_study_draws=69), seven(), None, StudySpec(model=model), False, "")
    # the 3 best only: 30 rollouts
    asked = checked_request(rules(tmp_path, max_study_draws=30), seven(), None, StudySpec(model=model, limit=3),
                            False, "")
    assert asked.study.rollouts(7) == 30
    bases = (BasePose(), BasePose(origin=(0.1, 0.0, 0.0)), BasePose(yaw=0.5))  # 3 bases x 7 candidates = 21
    with pytest.raises(RequestError, match=r"^request\.bases: 21 study rollouts, more than max_study_draws = 20$"):
        checked_request(rules(tmp_path, max_study_draws=20), seven(), None, StudySpec(bases=bases), False, "")


def test_an_uncertainty_study_with_every_sigma_zero_is_refused(tmp_path: Path) -> None:
    """Every sigma 0: each draw is the nominal scene, so P(feasible) would be 0 or 1 by construction."""
    with pytest.raises(RequestError, match=r"^uncertainty: every sigma is 0, so every draw is the nominal scene; "
                                           r"give at least one$"):
        checked_request(rules(tmp_path), seven(), None, StudySpec(model=PerturbationModel(draws=4)), False, "")
    for sigma in ("rot_sigma_rad", "trans_sigma_m", "forbidden_shift_sigma_m", "tumour_shift_sigma_m"):
        model = PerturbationModel(draws=4, **{sigma: 1e-3})
        assert checked_request(rules(tmp_path), seven(), None, StudySpec(model=model), False, "").study.model == model


def test_bag_dir_is_checked_even_when_not_recording(tmp_path: Path) -> None:
    with pytest.raises(BagDirError, match=r"^request\.bag_dir: '\.\./out' refused"):
        checked_request(rules(tmp_path), seven(), None, StudySpec(), False, "../out")
    assert checked_request(rules(tmp_path), seven(), None, StudySpec(), False, "sub").bag_dir is None
    recorded = checked_request(rules(tmp_path), seven(), None, StudySpec(), True, "sub")
    assert recorded.bag_dir == tmp_path.resolve() / "sub"
    always = IntakeRules(bag_root=str(tmp_path), always_record=True)
    assert checked_request(always, seven(), None, StudySpec(), False, "").bag_dir == tmp_path.resolve()


def test_the_call_takes_the_requests_candidates_weights_and_bag(tmp_path: Path) -> None:
    scene = builtin_scene()
    weights = CostWeights(w_x=2.0)
    asked = PlanRequest(candidates=seven(), weights=weights, study=StudySpec(), bag_dir=tmp_path)
    call = asked.call("plan_7", scene, dropped_points=3, notes=["a note"], called_at=12.5)
    assert call.plan_id == "plan_7" and call.scene.name == "plan plan_7"
    assert call.override_weights and call.scene.weights == weights
    np.testing.assert_array_equal(call.scene.candidates.points, seven().points)
    assert call.bag == tmp_path / "plan_7"
    assert (call.dropped_points, call.notes, call.called_at) == (3, ("a note",), 12.5)
    np.testing.assert_array_equal(call.scene.forbidden, scene.forbidden)  # the scene's geometry stays

    plain = PlanRequest(candidates=scene.candidates, weights=None, study=StudySpec(), bag_dir=None)
    call = plain.call("plan_8", scene, 0, (), 0.0)
    assert not call.override_weights and call.scene.weights == scene.weights and call.bag is None


def test_planner_settings_bound_max_plans_by_the_plan_scene_history() -> None:
    assert PlannerSettings(max_plans=PLAN_SCENES).max_plans == 16
    with pytest.raises(ValueError, match=r"^max_plans: must be in \[1, 16\], got 17$"):
        PlannerSettings(max_plans=17)
    settings = PlannerSettings(bag_dir="/bags", always_record=True, max_candidates=7)
    assert settings.intake() == IntakeRules(RequestBounds(max_candidates=7), "/bags", True, True)


def test_the_base_scene_keeps_the_scene_files_settings_with_the_overrides() -> None:
    scene = builtin_scene()
    base = PlannerSettings(steps=40, dt=0.005).base_scene(scene)
    assert (base.settings.steps, base.settings.dt) == (40, 0.005)
    assert base.weights == scene.weights and len(base.candidates) == len(scene.candidates)
    assert base.forbidden.shape == (0, 3) and base.path_poses.shape == (0, 7) and base.frame_id == ""
    np.testing.assert_array_equal(base.body_vertices, scene.body_vertices)


def test_study_driver_hands_out_each_base_job_once_and_notes_a_failed_study() -> None:
    plan = Plan(k=3)
    plan.run_candidates(1.0)
    scene = replace(builtin_scene(), candidates=plan.candidates)
    call = PlanRequest(candidates=plan.candidates, weights=None, study=StudySpec(bases=(BasePose(yaw=0.5),)),
                       bag_dir=None).call("p", scene, 0, (), 0.0)
    records: list[int] = []
    driver = StudyDriver(plan.session, lambda result, weights: records.append(result.candidate_id) or result,
                         lambda result: result)
    verdicts: list[Verdict] = []
    run = driver.start(call, CostWeights(), -1, 2.0, verdicts.append)
    assert records == [0, 1, 2] and run.plan.optimal_id is None  # every nominal result scored, no optimum
    assert [(j.candidate_id, j.base_number) for j in run.jobs] == [(0, 0), (1, 0), (2, 0)]
    job = driver.job("p", 2)
    assert job is not None and job.base == BasePose(yaw=0.5)
    driver.end("p")
    assert driver.job("p", 2) is None  # over: an order made meanwhile is dropped
    assert driver.answer(call, run, Verdict(PlanVerdict.NO_WORKER, "no worker")) is None
    assert plan.session.notes("p")[-1] == "studies not done: no worker"
