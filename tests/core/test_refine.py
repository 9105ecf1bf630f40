"""The finer search: dense grids of the surgeon's region and coarse-to-fine refinement inside it."""

from __future__ import annotations

import numpy as np

from incision_planner.core.metrics import StepSets
from incision_planner.core.model import CandidateGrid, Outcome, RolloutResult
from incision_planner.core.refine import dense_grid, refine
from incision_planner.core.scene import builtin_scene
from incision_planner.core.search import plan_scene

PAPER = CandidateGrid()
TARGET = np.array([-0.29, -0.0944 + 0.01 * 3.3, 0.75 + 0.01 * 4.6])  # off the 1 cm grid, inside the region


def bowl_rollout(scene, point, settings) -> RolloutResult:
    """A stand-in engine whose F is 2 kappa^2 with kappa = 1 + 1e4 |p - TARGET|^2: least at TARGET."""
    kappa = 1.0 + 1e4 * float(np.sum((np.asarray(point) - TARGET) ** 2))
    zeros = np.zeros(4)
    sets = StepSets(k_c=zeros, k_tau=zeros, k_a=zeros, k_delta=zeros, k_kappa=np.full(4, kappa))
    return RolloutResult(point=np.asarray(point, float), outcome=Outcome.FEASIBLE, reason_text="", steps_done=4,
                         sets=sets, max_rcm_error_m=0.0, max_tip_error_m=0.0, max_orientation_error_rad=0.0,
                         min_forbidden_distance_m=1.0, q0=None, times=np.zeros(0), joint_positions=np.zeros((0, 9)))


def test_dense_grid_covers_the_same_region() -> None:
    dense = dense_grid(PAPER, 0.002)
    assert dense.i_range == (5, 50) and dense.j_range == (5, 30)
    points = dense.candidates().points
    assert len(points) == 46 * 26
    coarse = PAPER.candidates().points
    np.testing.assert_allclose(points.min(axis=0), coarse.min(axis=0), atol=1e-12)
    np.testing.assert_allclose(points.max(axis=0), coarse.max(axis=0), atol=1e-12)
    # every paper grid point is also a dense grid point
    for p in coarse:
        assert np.min(np.linalg.norm(points - p, axis=1)) < 1e-12


def test_refinement_descends_towards_an_off_grid_minimum_inside_the_region() -> None:
    scene = builtin_scene()
    plan = plan_scene(scene, rollout=bowl_rollout)
    grid_best = plan.optimal
    np.testing.assert_allclose(grid_best.point, PAPER.origin + np.array([0, 0.03, 0.05]), atol=1e-12)  # nearest
    refined, summary = refine(scene, plan, PAPER, rollout=bowl_rollout, rounds=5, top_k=2)
    best = refined.optimal
    assert summary.rollouts == len(refined.candidates) - 60 > 0 and summary.rounds == 5
    assert summary.best_f == best.cost.f < grid_best.cost.f
    assert summary.improvement == (grid_best.cost.f - best.cost.f) / grid_best.cost.f
    # 5 halvings of 1 cm: the best point is within the last spacing (0.3125 mm) of TARGET per axis
    assert np.max(np.abs(best.point - TARGET)) <= 0.01 / 2**5
    # nothing leaves the surgeon's rectangle, nothing is simulated twice
    points = np.array([r.point for r in refined.candidates])
    lo, hi = PAPER.candidates().points.min(axis=0), PAPER.candidates().points.max(axis=0)
    assert np.all(points >= lo - 1e-12) and np.all(points <= hi + 1e-12)
    assert len({tuple(np.round(p, 9)) for p in points}) == len(points)
    assert [r.candidate_id for r in refined.candidates] == list(range(len(points)))
