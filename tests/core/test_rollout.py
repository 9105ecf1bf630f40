"""The reference rollout on the built-in scene: RCM kept, path tracked, exclusions reported with reasons."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from incision_planner.core.admittance import rcm_error
from incision_planner.core.chain import ToolChain
from incision_planner.core.model import CandidateGrid, Outcome, Scene, recorded_states
from incision_planner.core.reference_engine import simulate_candidate, solve_initial_configuration
from incision_planner.core.scene import builtin_scene
from incision_planner.core.trajectory import DesiredTrajectory


@pytest.fixture(scope="module")
def scene():
    return builtin_scene()


@pytest.fixture(scope="module")
def chain(scene) -> ToolChain:
    return scene.settings.chain.build()


@pytest.fixture(scope="module")
def corner_rollout(scene, chain):
    """The full 5000-step rollout of the paper's optimal corner (y_r, z_r) = (1, 1), trajectory kept every step."""
    settings = replace(scene.settings, record_every=1)
    return simulate_candidate(chain, scene, scene.candidates.points[0], settings)


def test_paper_grid_has_the_60_points_of_eq_28(scene) -> None:
    grid = CandidateGrid().candidates()
    assert len(grid) == 60
    expected = {(y, z): np.array([-0.29, -0.0944 + 0.01 * y, 0.75 + 0.01 * z]) for y in range(1, 11)
                for z in range(1, 7)}
    got = {tuple(int(v) for v in idx): p for idx, p in zip(grid.indices, grid.points, strict=True)}
    assert set(got) == set(expected)
    for key, point in expected.items():
        np.testing.assert_allclose(got[key], point, atol=1e-15)
    np.testing.assert_allclose(scene.candidates.points, grid.points)


def test_initial_configuration_is_rcm_consistent(scene, chain) -> None:
    p_c = scene.candidates.points[0]
    q, residual, failure = solve_initial_configuration(chain, p_c, scene.path_poses[0], np.array(scene.settings.seed_q))
    assert failure == "" and residual < 1e-10
    state = chain.kinematics(q)
    assert rcm_error(state, p_c) < 1e-10
    np.testing.assert_allclose(state.p_e, scene.path_poses[0, :3], atol=1e-10)
    along = state.x_w @ (p_c - state.p_w)
    assert 0.0 < along < 0.25


def test_corner_candidate_keeps_the_rcm_and_tracks_the_path(scene, chain, corner_rollout) -> None:
    result = corner_rollout
    assert result.outcome is Outcome.FEASIBLE, result.reason_text
    assert result.steps_done == 5000 and len(result.sets.k_kappa) == 5000
    # Re-evaluate the invariants independently from the recorded joint trajectory.
    trajectory = DesiredTrajectory(scene.path_poses, scene.duration)
    p_c = scene.candidates.points[0]
    rcm, tip = [], []
    for t, q in zip(result.times, result.joint_positions, strict=True):
        state = chain.kinematics(q)
        rcm.append(rcm_error(state, p_c))
        tip.append(np.linalg.norm(state.p_e - trajectory.sample(t).p))
    rcm, tip = np.array(rcm), np.array(tip)
    assert rcm.max() < 1e-5, rcm.max()
    transient = int(0.25 / scene.settings.dt)
    assert tip[transient:].max() < 1e-4, tip[transient:].max()
    assert result.max_rcm_error_m == pytest.approx(rcm.max(), rel=1e-9)
    # kappa of J_e is at least 1 by definition; the scene README reports about 6-9 here
    assert np.all(result.sets.k_kappa >= 1.0)


def test_orientation_error_converges(scene, chain, corner_rollout) -> None:
    from incision_planner.core.linalg import orientation_error

    trajectory = DesiredTrajectory(scene.path_poses, scene.duration)
    errors = []
    for t, q in zip(corner_rollout.times, corner_rollout.joint_positions, strict=True):
        errors.append(np.linalg.norm(orientation_error(chain.kinematics(q).R_e, trajectory.sample(t).R)))
    errors = np.array(errors)
    assert errors[250:].max() < 1e-3
    assert errors[-100:].max() < errors[250:].max() + 1e-12


def test_penetration_is_excluded_with_its_reason(scene, chain) -> None:
    """Put a forbidden point on the shaft at the start: the candidate is excluded at step 0, saying why."""
    p_c = scene.candidates.points[0]
    q, _, _ = solve_initial_configuration(chain, p_c, scene.path_poses[0], np.array(scene.settings.seed_q))
    state = chain.kinematics(q)
    on_shaft = state.p_w + 0.5 * (state.p_s - state.p_w)
    geometry = Scene(forbidden=on_shaft[None, :], tumour_center=scene.tumour_center, tumour_radius=0.01,
                            path_poses=scene.path_poses, duration=scene.duration)
    result = simulate_candidate(chain, geometry, p_c, replace(scene.settings, steps=10))
    assert result.outcome is Outcome.VIOLATES_FORBIDDEN_REGION
    assert result.steps_done == 0 and "link 0" in result.reason_text and "forbidden" in result.reason_text


def test_unreachable_and_ik_failures_are_reported(scene, chain) -> None:
    geometry = scene
    far = simulate_candidate(chain, geometry, np.array([3.0, 0.0, 0.5]), replace(scene.settings, steps=5))
    assert far.outcome is Outcome.UNREACHABLE and "reach" in far.reason_text
    # A seed that points the arm away and an iteration budget of 1 cannot converge.
    failed = simulate_candidate(chain, geometry, scene.candidates.points[0],
                                replace(scene.settings, steps=5, ik_max_iterations=1))
    assert failed.outcome is Outcome.IK_FAILED and "IK" in failed.reason_text


def test_divergent_tracking_is_excluded(scene, chain) -> None:
    """A tip-error bound far below what the discretisation achieves trips the divergence check."""
    result = simulate_candidate(chain, scene, scene.candidates.points[0],
                                replace(scene.settings, steps=300, tip_error_bound=1e-12))
    assert result.outcome is Outcome.TRACKING_DIVERGED and "tip error" in result.reason_text


def test_recorded_states_are_the_multiples_of_record_every_below_steps() -> None:
    for steps, every in ((1, 10), (10, 10), (11, 10), (1000, 10), (5000, 10), (7, 3)):
        assert recorded_states(steps, every) == len(range(0, steps, every))
