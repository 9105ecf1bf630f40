"""Target admittance model enforcing the incision as an RCM (eqs 7-10) with oriented path tracking (eqs 11-17).

The *reference* implementation: each equation as in the paper, the time derivatives by central differences along
the current joint velocity. ``Z`` is the orthonormal basis of ``null(A(q))`` closest to the fixed ``Z0``
(:func:`null_space_basis`), a smooth function of ``q``. Base frame, metres, radians; why: ``doc/design.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .chain import ChainState, ToolChain
from .linalg import orientation_error, right_pinv, skew
from .model import AdmittanceGains
from .trajectory import DesiredState


def constraint_coordinates(state: ChainState, p_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``x_c = B^T (p_s - p_c)`` (2,) and the task-space constraint Jacobian ``A_c`` (2, 6) (section III).

    ``B = [y_w z_w]``; ``|x_c|`` is the distance from the incision point to the shaft line.
    """
    B = state.R_w[:, 1:3]
    r = state.p_s - p_c
    A_c = B.T @ np.hstack([np.eye(3), skew(r)])
    return B.T @ r, A_c


def rcm_error(state: ChainState, p_c: np.ndarray) -> float:
    """Distance (m) from the incision point ``p_c`` to the shaft line through ``p_w`` along ``x_w``."""
    d = p_c - state.p_w
    return float(np.linalg.norm(d - state.x_w * (state.x_w @ d)))


def null_space_reference(A: np.ndarray) -> np.ndarray:
    """``Z0``: the last n-2 right singular vectors of ``A`` (2, n), shape (n-2, n)."""
    return np.linalg.svd(A)[2][2:]


def null_space_basis(A: np.ndarray, Z0: np.ndarray) -> np.ndarray:
    """Orthonormal rows spanning ``null(A)``, closest to ``Z0``: the polar factor of ``Z0 (I - A^+ A)``.

    Parameters
    ----------
    A : (2, n) full row rank.   Z0 : (n-2, n) reference basis.

    Returns
    -------
    Z : (n-2, n) with ``Z Z^T = I`` and ``A Z^T = 0``.
    """
    projector = np.eye(A.shape[1]) - right_pinv(A) @ A
    U, _, Vt = np.linalg.svd(Z0 @ projector, full_matrices=False)
    return U @ Vt


@dataclass
class StepQuantities:
    """Everything the model computed at one step (for metrics and diagnostics); base frame.

    state : ChainState.  x_c : (2,).  A : (2, n).  Z : (n-2, n).  J_l : (6, n-2+m).
    qddot : (n+m,) joint accelerations.  tip_error : (3,) p_e - p_d.  e_q : (3,) orientation error.
    """

    state: ChainState
    x_c: np.ndarray
    A: np.ndarray
    Z: np.ndarray
    J_l: np.ndarray
    qddot: np.ndarray
    tip_error: np.ndarray
    e_q: np.ndarray


class AdmittanceModel:
    """Eqs 8 and 13-15 for one candidate incision point.

    Parameters
    ----------
    chain : ToolChain
    p_c : (3,) incision point, base frame.
    Z0 : (n-2, n) reference null-space basis (see module docstring).
    gains : AdmittanceGains
    fd_step : float
        Step (in joint-space distance, radians) of the central differences for the time derivatives.
    """

    def __init__(
        self, chain: ToolChain, p_c: np.ndarray, Z0: np.ndarray, gains: AdmittanceGains | None = None,
        fd_step: float = 1e-6,
    ) -> None:
        self.chain = chain
        self.p_c = np.asarray(p_c, dtype=float)
        self.Z0 = Z0
        self.gains = gains or AdmittanceGains()
        self.fd_step = fd_step
        n, m = chain.n, chain.m
        self._selector = np.zeros((n + m, n - 2 + m))  # blockdiag(Z^T, I_m) of eq 11, Z part filled per call
        self._selector[n:, n - 2 :] = np.eye(m)

    def constrained(self, q: np.ndarray) -> tuple[ChainState, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(state, x_c, A (2, n), Z (n-2, n), J_l (6, n-2+m)) at ``q``: eqs 7 and 11."""
        state = self.chain.kinematics(q)
        x_c, A_c = constraint_coordinates(state, self.p_c)
        A = A_c @ state.J_s  # eq 7
        Z = null_space_basis(A, self.Z0)
        n = self.chain.n
        selector = self._selector.copy()
        selector[:n, : n - 2] = Z.T
        J_l = state.J_e @ selector  # eq 11
        return state, x_c, A, Z, J_l

    def _rates(self, q: np.ndarray, qdot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A_dot, Z_dot, J_l_dot) along ``qdot`` by central differences (zero when qdot == 0)."""
        speed = float(np.linalg.norm(qdot))
        if speed == 0.0:
            n = self.chain.n
            m = self.chain.m
            return np.zeros((2, n)), np.zeros((n - 2, n)), np.zeros((6, n - 2 + m))
        h = self.fd_step / speed  # time step so that the joint displacement is fd_step
        _, _, A_p, Z_p, Jl_p = self.constrained(q + h * qdot)
        _, _, A_m, Z_m, Jl_m = self.constrained(q - h * qdot)
        inv = 1.0 / (2.0 * h)
        return (A_p - A_m) * inv, (Z_p - Z_m) * inv, (Jl_p - Jl_m) * inv

    def step(self, q: np.ndarray, qdot: np.ndarray, desired: DesiredState) -> StepQuantities:
        """Joint accelerations of eqs 8 and 13-15 at (q, qdot) for the desired state; (n+m,) in ``qddot``."""
        g = self.gains
        n = self.chain.n
        state, x_c, A, Z, J_l = self.constrained(q)
        A_dot, Z_dot, J_l_dot = self._rates(q, qdot)
        qdot_k, qdot_a = qdot[:n], qdot[n:]

        # Constrained space, eq 8: h1 = A_dot qdot + 2a xdot_c + a^2 x_c.
        xdot_c = A @ qdot_k
        h1 = A_dot @ qdot_k + 2.0 * g.a * xdot_c + g.a**2 * x_c
        h2 = Z_dot @ qdot_k  # d(Z^{dagger T})/dt qdot_k, with Z^{dagger T} = Z

        # Path tracking, eqs 14-15. R~ = R_e R_d^T; d(R~ omega_d)/dt = omega_e x (R~ omega_d) + R~ omegadot_d.
        V_e = state.J_e @ qdot
        R_tilde = state.R_e @ desired.R.T
        omega_d_rot = R_tilde @ desired.omega
        tip_error = state.p_e - desired.p
        e_q = orientation_error(state.R_e, desired.R)
        feedforward = np.concatenate([desired.a, np.cross(V_e[3:], omega_d_rot) + R_tilde @ desired.omega_dot])
        damping = np.concatenate([g.d1 * (V_e[:3] - desired.v), g.d2 * (V_e[3:] - omega_d_rot)])
        stiffness = np.concatenate([g.k1 * tip_error, g.k2 * e_q])
        F = feedforward - damping - stiffness
        nu = np.concatenate([Z @ qdot_k, qdot_a])  # [xdot_f; qdot_a]
        u = right_pinv(J_l) @ (F - J_l_dot @ nu)  # eq 14
        u_c, u_a = u[: n - 2], u[n - 2 :]

        # Eq 8 with S = [A^+ Z^T]: qddot_k = -A^+ h1 + Z^T (u_c - h2); eq 13: qddot_a = u_a.
        qddot = np.concatenate([-right_pinv(A) @ h1 + Z.T @ (u_c - h2), u_a])
        return StepQuantities(state=state, x_c=x_c, A=A, Z=Z, J_l=J_l, qddot=qddot, tip_error=tip_error, e_q=e_q)
