"""The graph's studies without ROS (planning/study_driver.py): the jobs it hands out and the answer it builds from
their rollouts are the offline study's (core/studies/), whoever runs the rollouts."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from incision_planner.core.engines import rollout_engine
from incision_planner.core.model import Candidates
from incision_planner.core.scene import builtin_scene
from incision_planner.core.search import plan_scene, run_rollouts
from incision_planner.core.studies.bases import BasePose, run_bases, scene_in_base
from incision_planner.core.studies.uncertainty import PerturbationModel, apply_perturbation, run_uncertainty
from incision_planner.core.studies.weights import weight_sensitivity
from incision_planner.planning.study_driver import StudySpec, study_answer, study_jobs

FAST = rollout_engine("fast")


@pytest.fixture(scope="module")
def small():
    """Three candidates of the paper's grid over the first 120 steps of the path, and their nominal plan."""
    scene = builtin_scene()
    scene = replace(scene.with_candidates(Candidates.from_points(scene.candidates.points[[13, 28, 29]])),
                    settings=replace(scene.settings, steps=120))
    return scene, plan_scene(scene, rollout=FAST)


def _run(jobs):
    return run_rollouts(jobs, rollout=FAST, processes=1)


def test_the_graphs_jobs_and_answer_are_the_offline_studys(small) -> None:
    scene, plan = small
    model = PerturbationModel.clinical(draws=3, rot_sigma_deg=1.0, trans_sigma_mm=2.0, seed=5)
    bases = (BasePose(), BasePose(origin=(0.05, -0.02, 0.0), yaw=0.1))
    spec = StudySpec(model=model, limit=2, factor_range=(0.2, 5.0), bases=bases)
    run = study_jobs(spec, scene, plan)
    assert len(run.jobs) == spec.rollouts(3) == 3 * 2 + 2 * 3  # limit 2: two studied candidates
    draws = [j for j in run.jobs if j.perturbation is not None]
    assert [(j.draw, j.candidate_id) for j in draws] == [(d, c) for d in range(3) for c in run.studied]
    for job in draws:  # a draw moves the anatomy: the incision stays where it was planned
        np.testing.assert_array_equal(job.point, scene.candidates.points[job.candidate_id])
    # each job run as a worker would: the plan scene with the job's draw, or seen from the job's base
    outcomes = _run([(apply_perturbation(scene, j.perturbation) if j.perturbation is not None
                      else scene_in_base(scene, j.base), j.point) for j in run.jobs])
    answer = study_answer(run, scene, outcomes)
    assert answer.studies["uncertainty"] == run_uncertainty(scene, plan, model, run=_run, limit=2).to_json()
    assert answer.studies["weight_sensitivity"] == [
        i.to_json() for i in weight_sensitivity(plan.candidates, plan.weights, (0.2, 5.0))]
    assert answer.studies["bases"] == run_bases(scene, bases, run=_run).to_json()
    assert answer.uncertainty is not None and answer.uncertainty.robust_id is not None
    with pytest.raises(ValueError, match="studies: 1 rollouts for 12 jobs"):
        study_answer(run, scene, outcomes[:1])


def test_no_study_asked_is_no_job(small) -> None:
    scene, plan = small
    spec = StudySpec()
    assert not spec.asked and spec.rollouts(3) == 0
    run = study_jobs(spec, scene, plan)
    assert run.jobs == () and study_answer(run, scene, []).studies == {}
