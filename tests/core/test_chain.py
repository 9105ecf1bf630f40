"""Kinematics of robot + tool (eqs 1-6) and the constraint Jacobians (eqs 7, 11) against finite differences."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from incision_planner.core.admittance import (
    AdmittanceModel,
    constraint_coordinates,
    null_space_basis,
    null_space_reference,
    rcm_error,
)
from incision_planner.core.chain import ToolChain, ToolSpec
from incision_planner.core.robots import RobotSpec

H = 1e-6  # central-difference step (rad); truncation error O(H^2), round-off O(eps / H) ~ 1e-10


@pytest.fixture(scope="module", params=["kuka_lwr4plus", "panda"])
def chain(request: pytest.FixtureRequest) -> ToolChain:
    robot = RobotSpec() if request.param == "kuka_lwr4plus" else RobotSpec.panda()
    return ToolChain(robot, ToolSpec())


def random_configurations(chain: ToolChain, count: int, seed: int = 7) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1.5, 1.5, chain.dof) for _ in range(count)]


def rotation_rate(R_plus: np.ndarray, R_minus: np.ndarray) -> np.ndarray:
    """Base-frame angular displacement per unit step between two nearby rotations (central difference)."""
    return pin.log3(R_plus @ R_minus.T) / (2 * H)


def test_dimensions(chain: ToolChain) -> None:
    assert (chain.n, chain.m) == (7, 2)
    state = chain.kinematics(np.zeros(chain.dof))
    assert state.J_s.shape == (6, 7) and state.J_se.shape == (6, 2) and state.J_e.shape == (6, 9)
    assert state.link_jacobians.shape == (2, 6, 2)
    assert len(chain.joint_names) == 9


def test_kuka_matches_its_dh_forward_kinematics() -> None:
    """The Pinocchio model equals the product of the published DH transforms, and the shaft leaves along z_7."""
    chain = ToolChain()
    d = [0.3105, 0.0, 0.4, 0.0, 0.39, 0.0, 0.078]
    alpha = [math.pi / 2, -math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2, -math.pi / 2, 0.0]
    for q in random_configurations(chain, 20):
        T = np.eye(4)
        for i in range(7):
            c, s = math.cos(q[i]), math.sin(q[i])
            ca, sa = math.cos(alpha[i]), math.sin(alpha[i])
            T = T @ np.array([[c, -s * ca, s * sa, 0.0], [s, c * ca, -c * sa, 0.0], [0.0, sa, ca, d[i]],
                              [0.0, 0.0, 0.0, 1.0]])
        state = chain.kinematics(q)
        np.testing.assert_allclose(state.p_w, T[:3, 3], atol=1e-12)
        np.testing.assert_allclose(state.x_w, T[:3, 2], atol=1e-12)  # wrist = flange rotated by Ry(-pi/2)
        np.testing.assert_allclose(state.p_s, T[:3, 3] + 0.25 * T[:3, 2], atol=1e-12)
        np.testing.assert_allclose(state.R_s, state.R_w, atol=1e-15)


def test_tool_geometry_by_hand(chain: ToolChain) -> None:
    """R_se = Rz(qa1) Ry(qa2); p_se = Rz(qa1) [l1, 0, 0] + R_se [l2, 0, 0] (scene.json's tool description)."""
    for q in random_configurations(chain, 10):
        qa1, qa2 = q[7], q[8]
        Rz = np.array([[math.cos(qa1), -math.sin(qa1), 0], [math.sin(qa1), math.cos(qa1), 0], [0, 0, 1]])
        Ry = np.array([[math.cos(qa2), 0, math.sin(qa2)], [0, 1, 0], [-math.sin(qa2), 0, math.cos(qa2)]])
        state = chain.kinematics(q)
        np.testing.assert_allclose(state.R_se, Rz @ Ry, atol=1e-14)
        np.testing.assert_allclose(state.p_se, Rz @ [0.01, 0, 0] + Rz @ Ry @ [0.01, 0, 0], atol=1e-14)
        np.testing.assert_allclose(state.p_e, state.p_s + state.R_s @ state.p_se, atol=1e-14)  # eq 1
        np.testing.assert_allclose(state.R_e, state.R_s @ state.R_se, atol=1e-14)  # eq 2
        np.testing.assert_allclose(state.link_ends[1], state.p_s + state.R_s @ Rz @ [0.01, 0, 0], atol=1e-14)


def test_jacobians_against_finite_differences(chain: ToolChain) -> None:
    """J_s, J_se, J_e (eq 6) and the link Jacobians J_k of eq 21, column by column."""
    n = chain.n
    for q in random_configurations(chain, 5):
        state = chain.kinematics(q)
        for j in range(chain.dof):
            dq = np.zeros(chain.dof)
            dq[j] = H
            plus, minus = chain.kinematics(q + dq), chain.kinematics(q - dq)
            v_e = (plus.p_e - minus.p_e) / (2 * H)
            w_e = rotation_rate(plus.R_e, minus.R_e)
            np.testing.assert_allclose(state.J_e[:, j], np.concatenate([v_e, w_e]), atol=1e-8)
            if j < n:
                v_s = (plus.p_s - minus.p_s) / (2 * H)
                np.testing.assert_allclose(state.J_s[:, j], np.concatenate([v_s, rotation_rate(plus.R_s, minus.R_s)]),
                                           atol=1e-8)
            else:
                k = j - n
                v_se = (plus.p_se - minus.p_se) / (2 * H)
                w_se = pin.log3(plus.R_se @ minus.R_se.T) / (2 * H)
                np.testing.assert_allclose(state.J_se[:, k], np.concatenate([v_se, w_se]), atol=1e-8)
                for link in range(chain.m):
                    # End of link (link + 1) relative to {s}, in base axes: only joints up to it move it.
                    rel_plus = plus.R_s.T @ (plus.link_ends[link + 1] - plus.p_s)
                    rel_minus = minus.R_s.T @ (minus.link_ends[link + 1] - minus.p_s)
                    v = state.R_s @ (rel_plus - rel_minus) / (2 * H)
                    np.testing.assert_allclose(state.link_jacobians[link, :3, k], v, atol=1e-8)
                    if k > link:
                        np.testing.assert_array_equal(state.link_jacobians[link, :, k], 0.0)


def test_eq6_equals_the_whole_chain_model(chain: ToolChain) -> None:
    for q in random_configurations(chain, 10):
        np.testing.assert_allclose(chain.kinematics(q).J_e, chain.tip_jacobian_whole_chain(q), atol=1e-12)


def test_constraint_jacobian_A_and_null_space(chain: ToolChain) -> None:
    """x_c_dot = A q_k_dot (eq 7); Z has orthonormal rows in null(A); J_l maps free velocities to V_e (eq 11)."""
    rng = np.random.default_rng(3)
    n = chain.n
    for q in random_configurations(chain, 4):
        state = chain.kinematics(q)
        p_c = state.p_w + 0.1 * state.x_w + rng.normal(scale=0.01, size=3)
        x_c, A_c = constraint_coordinates(state, p_c)
        A = A_c @ state.J_s
        assert abs(np.linalg.norm(x_c) - rcm_error(state, p_c)) < 1e-14
        for j in range(n):
            dq = np.zeros(chain.dof)
            dq[j] = H
            xp = constraint_coordinates(chain.kinematics(q + dq), p_c)[0]
            xm = constraint_coordinates(chain.kinematics(q - dq), p_c)[0]
            np.testing.assert_allclose(A[:, j], (xp - xm) / (2 * H), atol=1e-8)
        Z = null_space_basis(A, null_space_reference(A))
        np.testing.assert_allclose(Z @ Z.T, np.eye(n - 2), atol=1e-12)
        np.testing.assert_allclose(A @ Z.T, 0.0, atol=1e-12)

        model = AdmittanceModel(chain, p_c, null_space_reference(A))
        _, _, _, Z_model, J_l = model.constrained(q)
        nu = rng.normal(size=n - 2 + chain.m)
        qdot = np.concatenate([Z_model.T @ nu[: n - 2], nu[n - 2 :]])
        np.testing.assert_allclose(J_l @ nu, state.J_e @ qdot, atol=1e-12)
        # and a motion along the free space keeps x_c constant to first order
        xp = constraint_coordinates(chain.kinematics(q + H * qdot), p_c)[0]
        xm = constraint_coordinates(chain.kinematics(q - H * qdot), p_c)[0]
        np.testing.assert_allclose((xp - xm) / (2 * H), 0.0, atol=1e-8)


def test_null_space_basis_is_closest_to_reference() -> None:
    """For A = [I_2 0], null(A) is spanned by e_3..e_n; the polar factor of a rotated reference stays in it."""
    n = 5
    A = np.hstack([np.eye(2), np.zeros((2, n - 2))])
    Z0 = np.hstack([np.full((n - 2, 2), 0.3), np.eye(n - 2)])
    Z = null_space_basis(A, Z0)
    np.testing.assert_allclose(Z, np.hstack([np.zeros((n - 2, 2)), np.eye(n - 2)]), atol=1e-12)
