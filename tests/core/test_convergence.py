"""The convergence check (core/studies/convergence.py, `--check-convergence`): the best K candidates at dt/2.

Expected values are identities and hand-made cases, not the engine's output: dt/2 keeps the duration and the
recorded times; a "finer" run that returns the plan's own rollouts changes nothing (every verdict holds, F moved
0); swapping the two best candidates' rollouts swaps the optimum (the optimum and the order fail, F moved by the
two F's relative difference).
"""

from __future__ import annotations

from dataclasses import replace

import pytest

from incision_planner.core.fast import fast_rollout
from incision_planner.core.scene import builtin_scene
from incision_planner.core.search import plan_scene, run_rollouts
from incision_planner.core.studies.convergence import (
    best_feasible,
    checked_candidates,
    convergence_from_rollouts,
    convergence_jobs,
    halved_step,
    run_convergence,
)
from incision_planner.core.studies.weights import weight_sensitivity


@pytest.fixture(scope="module")
def small_plan():
    """A 2 x 3 corner of the built-in grid around its optimum, the whole path (fast engine): six feasible candidates,
    where w_tau's interval ends at another candidate."""
    scene = builtin_scene()
    grid = replace(scene.grid, i_range=(2, 3), j_range=(2, 4))
    scene = scene.with_candidates(grid.candidates(), grid)
    plan = plan_scene(scene, rollout=fast_rollout, processes=1)
    rollouts = run_rollouts([(scene, p) for p in scene.candidates.points], rollout=fast_rollout, processes=1)
    return scene, plan, rollouts


def test_half_the_step_keeps_the_duration_and_the_recorded_times() -> None:
    settings = builtin_scene().settings
    half = halved_step(settings)
    assert half.dt == settings.dt / 2 and half.steps == 2 * settings.steps
    assert half.dt * half.steps == settings.dt * settings.steps
    assert half.dt * half.record_every == settings.dt * settings.record_every


def test_the_jobs_are_the_best_feasible_and_the_interval_runners_up_at_half_the_step(small_plan) -> None:
    scene, plan, _ = small_plan
    factors = (0.1, 10.0)
    jobs = convergence_jobs(scene, plan, 1, factors)
    feasible = sorted((r.cost.f, r.candidate_id) for r in plan.candidates if r.cost is not None)
    ids = [cid for cid, _, _ in jobs]
    runners_up = {c for i in weight_sensitivity(plan.candidates, plan.weights, factors)
                  for c in (i.low_runner_up, i.high_runner_up)} - {None}
    assert runners_up, "the small plan's intervals end at another candidate"
    assert set(ids) == {feasible[0][1]} | runners_up == set(checked_candidates(plan, 1, factors))
    assert ids == [cid for _, cid in feasible if cid in set(ids)]  # best F at dt first
    assert [cid for _, cid in feasible[:3]] == best_feasible(plan, 3)
    assert all(job.settings.dt == scene.settings.dt / 2 for _, job, _ in jobs)
    with pytest.raises(ValueError, match=r"convergence\.candidates"):
        convergence_jobs(scene, plan, 0)


def test_the_plan_s_own_rollouts_hold_everything_and_move_nothing(small_plan) -> None:
    scene, plan, rollouts = small_plan
    ids = best_feasible(plan, 4)
    check = convergence_from_rollouts(plan, scene, ids, [rollouts[c] for c in ids])
    assert check.holds and check.optimum_holds and check.order_holds and check.intervals_hold
    assert check.max_relative_f_change == 0.0
    assert check.f_dt == check.f_half_dt
    document = check.to_json()
    assert document["holds"] is True and document["candidates"] == ids


def test_swapping_the_two_best_swaps_the_optimum(small_plan) -> None:
    scene, plan, rollouts = small_plan
    ids = best_feasible(plan, 3)
    swapped = [rollouts[ids[1]], rollouts[ids[0]], rollouts[ids[2]]]
    check = convergence_from_rollouts(plan, scene, ids, swapped)
    assert not check.optimum_holds and not check.order_holds and not check.holds
    assert check.outcomes_hold
    f0, f1 = check.f_dt[0], check.f_dt[1]
    assert check.f_half_dt[:2] == (f1, f0)
    assert check.max_relative_f_change == pytest.approx(max(abs(f1 - f0) / f0, abs(f0 - f1) / f1), rel=1e-12)


def test_the_check_runs_the_jobs_it_names(small_plan) -> None:
    scene, plan, _ = small_plan
    asked = []

    def run(jobs):
        asked.extend(jobs)
        return run_rollouts(jobs, rollout=fast_rollout, processes=1)

    check = run_convergence(scene, plan, run=run, limit=2)
    assert len(asked) == len(checked_candidates(plan, 2))
    assert all(s.settings.steps == 2 * scene.settings.steps for s, _ in asked)
    assert list(check.candidates) == checked_candidates(plan, 2)
    assert list(check.candidates)[:2] == best_feasible(plan, 2)
