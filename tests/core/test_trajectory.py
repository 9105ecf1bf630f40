"""The desired trajectory built from tool-tip poses: interpolation, time law, derivatives."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from incision_planner.core.linalg import matrix_to_quat, orientation_error, quat_to_matrix
from incision_planner.core.scene import builtin_scene
from incision_planner.core.trajectory import DesiredTrajectory, NaturalCubicSpline, minimum_jerk


def test_spline_reproduces_a_cubic_with_zero_end_curvature_and_knots() -> None:
    """A natural spline through samples of a straight line is the line; through any data it hits the knots."""
    u = np.linspace(0, 1, 6)
    line = NaturalCubicSpline(np.stack([2 * u + 1, -u], axis=1))
    for x in (0.0, 0.13, 0.5, 0.99, 1.0):
        value, first, second = line.evaluate(x)
        np.testing.assert_allclose(value, [2 * x + 1, -x], atol=1e-14)
        np.testing.assert_allclose(first, [2, -1], atol=1e-12)
        np.testing.assert_allclose(second, [0, 0], atol=1e-10)
    rng = np.random.default_rng(0)
    data = rng.normal(size=(9, 3))
    spline = NaturalCubicSpline(data)
    for i in range(9):
        np.testing.assert_allclose(spline.evaluate(i / 8)[0], data[i], atol=1e-13)
    assert np.allclose(spline.evaluate(0.0)[2], 0.0) and np.allclose(spline.evaluate(1.0)[2], 0.0)


def test_spline_derivatives_are_continuous_and_match_differences() -> None:
    rng = np.random.default_rng(1)
    spline = NaturalCubicSpline(rng.normal(size=(7, 2)))
    h = 1e-6
    for x in (np.arange(6) + 0.37) / 6:  # inside the segments: the third derivative jumps at the knots
        _, first, second = spline.evaluate(x)
        np.testing.assert_allclose(first, (spline.evaluate(x + h)[0] - spline.evaluate(x - h)[0]) / (2 * h), atol=1e-6)
        np.testing.assert_allclose(second, (spline.evaluate(x + h)[1] - spline.evaluate(x - h)[1]) / (2 * h),
                                   atol=1e-5)
    knot = 3 / 6  # C2 across a knot
    for k in range(3):
        np.testing.assert_allclose(spline.evaluate(knot - 1e-12)[k], spline.evaluate(knot + 1e-12)[k], atol=1e-8)


def test_minimum_jerk_law() -> None:
    """s(0) = 0, s(T) = 1, s(T/2) = 1/2, zero rate and acceleration at both ends, peak rate 15/(8T)."""
    T = 10.0
    assert minimum_jerk(0.0, T) == (0.0, 0.0, 0.0)
    assert minimum_jerk(T, T) == (1.0, 0.0, 0.0)
    s, ds, dds = minimum_jerk(T / 2, T)
    assert s == pytest.approx(0.5) and ds == pytest.approx(15 / (8 * T)) and dds == pytest.approx(0.0, abs=1e-12)


@pytest.fixture(scope="module")
def builtin_trajectory() -> DesiredTrajectory:
    scene = builtin_scene()
    return DesiredTrajectory(scene.path_poses, scene.duration)


def test_builtin_path_follows_the_analytic_circle(builtin_trajectory: DesiredTrajectory) -> None:
    """The scene's path is a circle of radius 1.1 cm around the tumour centre: the interpolation stays on it."""
    centre = builtin_scene().tumour_center
    for t in np.linspace(0, 10, 401):
        radius = np.linalg.norm(builtin_trajectory.sample(t).p - centre)
        assert abs(radius - 0.011) < 2e-7


def test_desired_derivatives_match_finite_differences(builtin_trajectory: DesiredTrajectory) -> None:
    h = 1e-5
    for t in np.linspace(0.3, 9.7, 17):
        now = builtin_trajectory.sample(t)
        plus, minus = builtin_trajectory.sample(t + h), builtin_trajectory.sample(t - h)
        np.testing.assert_allclose(now.v, (plus.p - minus.p) / (2 * h), atol=1e-8)
        np.testing.assert_allclose(now.a, (plus.v - minus.v) / (2 * h), atol=1e-7)
        # base-frame angular velocity: R(t+h) R(t-h)^T = exp(2h omega^)
        np.testing.assert_allclose(now.omega, pin.log3(plus.R @ minus.R.T) / (2 * h), atol=1e-7)
        np.testing.assert_allclose(now.omega_dot, (plus.omega - minus.omega) / (2 * h), atol=1e-6)
        np.testing.assert_allclose(now.R @ now.R.T, np.eye(3), atol=1e-12)


def test_trajectory_passes_through_the_poses_and_rests_at_the_ends(builtin_trajectory: DesiredTrajectory) -> None:
    poses = builtin_scene().path_poses
    start, end = builtin_trajectory.sample(0.0), builtin_trajectory.sample(10.0)
    np.testing.assert_allclose(start.p, poses[0, :3], atol=1e-14)
    np.testing.assert_allclose(end.p, poses[-1, :3], atol=1e-14)
    for state in (start, end):
        np.testing.assert_allclose(state.v, 0.0, atol=1e-15)
        np.testing.assert_allclose(state.omega, 0.0, atol=1e-15)
    np.testing.assert_allclose(start.R, quat_to_matrix(poses[0, 3:] / np.linalg.norm(poses[0, 3:])), atol=1e-12)


def test_quaternion_helpers_and_orientation_error() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = quat_to_matrix(q)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        q2 = matrix_to_quat(R)
        assert min(np.abs(q2 - q).max(), np.abs(q2 + q).max()) < 1e-12
    # e_q = 2 n e = sin(theta) * axis for a rotation by theta about axis
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    theta = 0.3
    R_err = pin.exp3(theta * axis)
    R_d = quat_to_matrix(np.array([0.1, 0.2, 0.3, 0.9]) / np.linalg.norm([0.1, 0.2, 0.3, 0.9]))
    np.testing.assert_allclose(orientation_error(R_err @ R_d, R_d), np.sin(theta) * axis, atol=1e-12)


def test_trajectory_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="poses"):
        DesiredTrajectory(np.zeros((1, 7)), 1.0)
    poses = np.tile([0, 0, 0, 0, 0, 0, 1.0], (3, 1))
    poses[1, 3:] = 0.0
    with pytest.raises(ValueError, match="zero quaternion at index 1"):
        DesiredTrajectory(poses, 1.0)
    with pytest.raises(ValueError, match="duration"):
        DesiredTrajectory(np.tile([0, 0, 0, 0, 0, 0, 1.0], (3, 1)), 0.0)
