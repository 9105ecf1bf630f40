"""The fast engine's compiled pieces one at a time, for tests and microbenchmarks: kinematics, one model
evaluation, real rollout states, isotropy and repulsion over given sequences (each call allocates; the rollout
kernel does not). Arrays in the base frame, metres, radians, seconds.
"""

from __future__ import annotations

import numpy as np

from . import kernels as fk
from .fast import DEFAULT_MARGIN, ChainArrays, FastCloud, _chain_for, _trajectory_for, initial_state
from .model import Outcome, Scene, SimulationSettings

__all__ = ["isotropy_sequence", "kinematics_arrays", "repulsion_sequence", "scalar_states", "step_arrays"]


def kinematics_arrays(arrays: ChainArrays, q: np.ndarray) -> dict[str, np.ndarray]:
    """Compiled kinematics at ``q`` (n + m,): ``p_w, p_s, link_ends (m + 1, 3), R_e, J_e (6, n + m), z, o``.

    For tests and diagnostics (one call allocates; the rollout kernel does not).
    """
    q = np.asarray(q, dtype=float)
    nj = arrays.n + arrays.m
    o = np.zeros((nj, 3))
    z = np.zeros((nj, 3))
    Rb = np.zeros((nj, 3, 3))
    pts = np.zeros((arrays.m + 2, 3))
    R_e = np.zeros((3, 3))
    fk.kinematics(q, arrays.jR, arrays.jt, arrays.jax, arrays.jtype, arrays.n, arrays.m, arrays.frame_R,
                  arrays.frame_t, o, z, Rb, pts, R_e)
    p_e = pts[-1]
    J_e = np.zeros((6, nj))
    J_e[:3] = np.cross(z, p_e - o).T
    J_e[3:] = z.T
    R_w = Rb[arrays.n - 1] @ arrays.frame_R[0]
    return {"p_w": pts[0].copy(), "p_s": pts[1].copy(), "link_ends": pts[1:].copy(), "R_e": R_e, "R_w": R_w,
            "J_e": J_e, "z": z, "o": o}


def step_arrays(
    arrays: ChainArrays, q: np.ndarray, qdot: np.ndarray, desired_row: np.ndarray, p_c: np.ndarray,
    Z0: np.ndarray, gains: np.ndarray,
) -> dict[str, np.ndarray | float]:
    """One compiled model evaluation (eqs 7-15); returns ``qddot`` and the intermediate matrices (tests)."""
    W = fk.make_workspace(arrays.n, arrays.m)
    out = np.zeros(arrays.n + arrays.m)
    rcm, tip, orient = fk.eval_step(
        np.asarray(q, float), np.asarray(qdot, float), np.asarray(desired_row, float).reshape(1, 24), 0,
        np.asarray(p_c, float),
        np.ascontiguousarray(Z0), np.asarray(gains, float), arrays.jR, arrays.jt, arrays.jax, arrays.jtype,
        arrays.n, arrays.m, arrays.frame_R, arrays.frame_t, W, out,
    )
    return {"qddot": out, "J_e": W[5].copy(), "J_e_dot": W[6].copy(), "A": W[7].copy(), "A_dot": W[8].copy(),
            "Z": W[16].copy(), "Z_dot": W[17].copy(), "J_l": W[20].copy(), "rcm": rcm, "tip": tip,
            "orient": orient}


def scalar_states(scene: Scene, settings: SimulationSettings, count: int, steps: int
                  ) -> tuple[ChainArrays, np.ndarray, np.ndarray, list[tuple[np.ndarray, ...]]]:
    """States of real rollouts (tests, microbenchmarks): ``count`` candidates of ``scene`` spread over its grid
    (far apart first) that pass reachability and IK, each stepped ``steps`` steps by the compiled model and the
    rollout's semi-implicit Euler. Returns the chain's arrays, the desired table (steps, 24), the gains (5,) and
    per candidate ``(p_c (3,), Z0, qs (steps, nj), qds (steps, nj))``: the state before step 0 .. steps - 1."""
    chain, arrays = _chain_for(settings.chain)
    trajectory, table = _trajectory_for(scene, settings.dt, steps)
    g = settings.gains
    gains = np.array([g.a, g.k1, g.k2, g.d1, g.d2])
    points = np.asarray(scene.candidates.points, dtype=float)
    spread = np.argsort(np.arange(len(points)) % max(1, len(points) // count), kind="stable")
    states: list[tuple[np.ndarray, ...]] = []
    for p_c in points[spread]:
        start = initial_state(chain, p_c.copy(), trajectory.poses[0], settings)
        if isinstance(start[0], Outcome):
            continue
        q, Z0 = start
        W, out, qd = fk.make_workspace(arrays.n, arrays.m), np.zeros(q.size), np.zeros(q.size)
        qs, qds = np.zeros((steps, q.size)), np.zeros((steps, q.size))
        for phi in range(steps):
            qs[phi], qds[phi] = q, qd
            fk.eval_step(q, qd, table, phi, p_c, Z0, gains, arrays.jR, arrays.jt, arrays.jax, arrays.jtype,
                         arrays.n, arrays.m, arrays.frame_R, arrays.frame_t, W, out)
            qd = qd + out * settings.dt
            q = q + qd * settings.dt
        states.append((p_c.copy(), Z0, qs, qds))
        if len(states) == count:
            break
    return arrays, table, gains, states


def isotropy_sequence(jacobians: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``kappa`` (eq 24) of each matrix of ``jacobians`` (T, 6, nj) in turn, with one warm-started state as
    the rollout keeps it (for tests).

    Returns
    -------
    kappa : (T,) ``sigma_max / sigma_min`` (``inf`` when rank-deficient).
    refined : (T,) bool, True where the extreme eigenvalues were refined from the previous matrix's
        eigenvectors instead of a full decomposition.
    """
    jacobians = np.asarray(jacobians, dtype=np.float64)
    JJ, V6, B6, T6 = np.zeros((6, 6)), np.eye(6), np.zeros((6, 6)), np.zeros((6, 6))
    ext = np.full((fk.EXT_ROWS, 6), np.nan)
    piv = np.zeros(6, dtype=np.int64)
    kappa = np.zeros(len(jacobians))
    refined = np.zeros(len(jacobians), dtype=bool)
    for i, jac in enumerate(jacobians):
        kappa[i], refined[i] = fk.isotropy_warm(np.ascontiguousarray(jac), JJ, V6, B6, T6, ext, piv)
    return kappa, refined


def repulsion_sequence(
    cloud: FastCloud, arrays: ChainArrays, configurations: np.ndarray, p_c: np.ndarray, d_c: float, d_0: float,
    k_rep: float, margin: float = DEFAULT_MARGIN,
) -> tuple[np.ndarray, np.ndarray, int]:
    """The culled repulsion of the rollout over a sequence of configurations (T, n + m), one cull state.

    Returns
    -------
    forces : (T, 4 + m) ``F_r`` of eq 20 (NaN where penetrated).
    info : (T, 4) [min distance, its link, resolved (1: the minimum is exact), penetrated (1/0)].
    refreshes : total link refreshes.
    """
    configurations = np.atleast_2d(np.asarray(configurations, dtype=float))
    T = configurations.shape[0]
    nj = arrays.n + arrays.m
    seg = np.zeros((T, arrays.m + 2, 3))
    xw = np.zeros((T, 3))
    z = np.zeros((T, nj, 3))
    o = np.zeros((T, nj, 3))
    for i, q in enumerate(configurations):
        k = kinematics_arrays(arrays, q)
        seg[i, 0] = k["p_w"]
        seg[i, 1:] = k["link_ends"]
        xw[i] = k["R_w"][:, 0]
        z[i] = k["z"]
        o[i] = k["o"]
    forces = np.zeros((T, 4 + arrays.m))
    info = np.zeros((T, 4))
    refreshes = fk.repulse_sequence(seg,  # type: ignore[call-arg]  # numba's Dispatcher, as above
                                    xw, z, o, arrays.n, np.asarray(p_c, float), float(d_c), float(d_0),
                                    float(k_rep), *cloud.arrays, float(margin), forces, info)
    return forces, info, int(refreshes)
