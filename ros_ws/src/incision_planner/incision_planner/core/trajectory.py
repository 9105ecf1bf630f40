"""The desired oriented tool-tip trajectory built from a sequence of poses (what a ``PoseArray`` carries).

The poses are knots at uniform values of a path parameter ``u in [0, 1]``; positions by a natural cubic spline
in ``u``, orientations by a natural cubic spline of the sign-continuous unit quaternions, renormalised (C2,
through every knot); the time law is minimum jerk ``u = 10 tau^3 - 15 tau^4 + 6 tau^5``, ``tau = t / t_o``.
``omega_d`` and its derivative are in the base frame: ``omega = 2 vec(Qdot * Q^-1)``,
``omegadot = 2 vec(Qddot * Q^-1)``. Positions in metres, time in seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .linalg import quat_conj, quat_mul, quat_to_matrix


class NaturalCubicSpline:
    """Natural cubic spline through ``values[i]`` at uniformly spaced knots ``u_i = i / (P - 1)`` of [0, 1].

    Parameters
    ----------
    values : ndarray, shape (P, D), P >= 2
    """

    def __init__(self, values: np.ndarray) -> None:
        values = np.asarray(values, dtype=float)
        if values.ndim != 2 or values.shape[0] < 2:
            raise ValueError(f"values: expected shape (P >= 2, D), got {values.shape}")
        self.values = values
        self.segments = values.shape[0] - 1
        self.h = 1.0 / self.segments
        self.second = self._second_derivatives(values, self.h)

    @staticmethod
    def _second_derivatives(y: np.ndarray, h: float) -> np.ndarray:
        """Solve the tridiagonal system for the knot second derivatives M_i with M_0 = M_{P-1} = 0 (Thomas)."""
        p = y.shape[0]
        M = np.zeros_like(y)
        if p < 3:
            return M
        rhs = 6.0 * (y[2:] - 2.0 * y[1:-1] + y[:-2]) / (h * h)  # (P-2, D), system diag 4, off-diag 1
        k = p - 2
        c = np.empty(k)
        d = np.empty_like(rhs)
        c[0] = 1.0 / 4.0
        d[0] = rhs[0] / 4.0
        for i in range(1, k):
            denom = 4.0 - c[i - 1]
            c[i] = 1.0 / denom
            d[i] = (rhs[i] - d[i - 1]) / denom
        M[k] = d[k - 1]
        for i in range(k - 2, -1, -1):
            M[i + 1] = d[i] - c[i] * M[i + 2]
        return M

    def evaluate(self, u: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value and first two derivatives w.r.t. ``u`` at ``u`` (clamped to [0, 1]); each of shape (D,)."""
        value, first, second = self.evaluate_many(np.array([float(u)]))
        return value[0], first[0], second[0]

    def evaluate_many(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`evaluate` at every ``u`` of shape (K,) (clamped to [0, 1]); each result of shape (K, D)."""
        u = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)
        h = self.h
        i = np.minimum((u / h).astype(np.int64), self.segments - 1)
        a = ((i + 1) * h - u)[:, None]  # distance to the right knot
        b = (u - i * h)[:, None]  # distance to the left knot
        y0, y1 = self.values[i], self.values[i + 1]
        m0, m1 = self.second[i], self.second[i + 1]
        value = (m0 * a**3 + m1 * b**3) / (6 * h) + (y0 / h - m0 * h / 6) * a + (y1 / h - m1 * h / 6) * b
        first = (-m0 * a**2 + m1 * b**2) / (2 * h) - (y0 / h - m0 * h / 6) + (y1 / h - m1 * h / 6)
        second = (m0 * a + m1 * b) / h
        return value, first, second


def minimum_jerk(t: float, duration: float) -> tuple[float, float, float]:
    """``s(t)`` of the minimum-jerk time law and its first two time derivatives; constant outside [0, t_o]."""
    tau = min(max(t / duration, 0.0), 1.0)
    s = tau**3 * (10 - 15 * tau + 6 * tau**2)
    if t <= 0.0 or t >= duration:
        return s, 0.0, 0.0
    ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration
    dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / duration**2
    return s, ds, dds


@dataclass(frozen=True)
class DesiredState:
    """The desired tip motion at one time; base frame, metres, radians.

    p : (3,) position p_d; v : (3,) its velocity; a : (3,) its acceleration.
    quat : (4,) Q_d as [x, y, z, w]; R : (3, 3) its rotation matrix R_d.
    omega : (3,) omega_d; omega_dot : (3,) its time derivative.
    """

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    quat: np.ndarray
    R: np.ndarray
    omega: np.ndarray
    omega_dot: np.ndarray


def _normalised_derivatives(q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> tuple[np.ndarray, ...]:
    """Derivatives of ``n = q / |q|`` given those of ``q`` (all w.r.t. the same parameter)."""
    r = np.linalg.norm(q)
    n = q / r
    dr = n @ dq
    dn = (dq - n * dr) / r
    ddr = dn @ dq + n @ ddq
    ddn = (ddq - 2.0 * dn * dr - n * ddr) / r
    return n, dn, ddn


class DesiredTrajectory:
    """Smooth desired trajectory through tool-tip poses over ``duration`` seconds.

    Parameters
    ----------
    poses : ndarray, shape (P, 7), P >= 2
        Tool-tip poses ``x, y, z, qx, qy, qz, qw`` in the base frame (quaternions need not be unit or
        sign-continuous; they are normalised and made continuous here).
    duration : float
        ``t_o``, seconds.
    """

    def __init__(self, poses: np.ndarray, duration: float) -> None:
        poses = np.asarray(poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 7 or poses.shape[0] < 2:
            raise ValueError(f"poses: expected shape (P >= 2, 7), got {poses.shape}")
        if not np.all(np.isfinite(poses)):
            raise ValueError("poses: non-finite values")
        if not (np.isfinite(duration) and duration > 0):
            raise ValueError(f"duration: must be positive, got {duration}")
        quats = poses[:, 3:].copy()
        norms = np.linalg.norm(quats, axis=1)
        if np.any(norms < 1e-9):
            raise ValueError(f"poses: zero quaternion at index {int(np.argmin(norms))}")
        quats /= norms[:, None]
        for i in range(1, len(quats)):  # q and -q are the same rotation: keep the spline on one sheet
            if quats[i] @ quats[i - 1] < 0:
                quats[i] = -quats[i]
        self.poses = np.hstack([poses[:, :3], quats])
        self.duration = float(duration)
        self._position = NaturalCubicSpline(poses[:, :3])
        self._quaternion = NaturalCubicSpline(quats)

    def sample(self, t: float) -> DesiredState:
        """The desired state at time ``t`` (seconds; held at the ends outside [0, t_o])."""
        s, ds, dds = minimum_jerk(t, self.duration)
        p, dp, ddp = self._position.evaluate(s)
        qs, dqs, ddqs = self._quaternion.evaluate(s)
        n, dn, ddn = _normalised_derivatives(qs, dqs, ddqs)
        dquat = dn * ds
        ddquat = ddn * ds * ds + dn * dds
        conj = quat_conj(n)
        omega = 2.0 * quat_mul(dquat, conj)[:3]
        omega_dot = 2.0 * quat_mul(ddquat, conj)[:3]
        return DesiredState(
            p=p, v=dp * ds, a=ddp * ds * ds + dp * dds, quat=n, R=quat_to_matrix(n), omega=omega,
            omega_dot=omega_dot,
        )
