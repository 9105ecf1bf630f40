"""The kinematics and small algebra of :mod:`.kinematics` and :mod:`.algebra` for ``LANES`` independent states at
once (structure of arrays: every per-state array has a trailing lane axis of length ``LANES``).

Each function computes, per lane, what its scalar namesake computes (same formulas, same stopping rules); the
chain arrays are shared by all lanes. Part of the fast engine's kernels (:mod:`.kernels`); base frame, float64.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .options import EPS, KERNEL, LANES, TASK


@njit(**KERNEL)
def kinematics_lanes(q, jR, jt, jax, jtype, n, frame_R, frame_t, o, z, Rb, pts, R_e, cs):
    """:func:`.kinematics.kinematics` per lane: ``q`` (nj, L); outputs ``o, z`` (nj, 3, L), ``Rb`` (nj, 3, 3, L),
    ``pts`` (m + 2, 3, L), ``R_e`` (3, 3, L); ``cs`` (2, L) scratch (cos, sin of the joint angle)."""
    nj = q.shape[0]
    for j in range(nj):
        if j == 0:
            for a in range(3):
                for ln in range(LANES):
                    o[0, a, ln] = jt[0, a]
                for b in range(3):
                    for ln in range(LANES):
                        Rb[0, a, b, ln] = jR[0, a, b]
        else:
            for a in range(3):
                for ln in range(LANES):
                    o[j, a, ln] = o[j - 1, a, ln] + (Rb[j - 1, a, 0, ln] * jt[j, 0] + Rb[j - 1, a, 1, ln] * jt[j, 1]
                                                   + Rb[j - 1, a, 2, ln] * jt[j, 2])
                for b in range(3):
                    for ln in range(LANES):
                        Rb[j, a, b, ln] = (Rb[j - 1, a, 0, ln] * jR[j, 0, b] + Rb[j - 1, a, 1, ln] * jR[j, 1, b]
                                          + Rb[j - 1, a, 2, ln] * jR[j, 2, b])
        for a in range(3):
            for ln in range(LANES):
                z[j, a, ln] = Rb[j, a, 0, ln] * jax[j, 0] + Rb[j, a, 1, ln] * jax[j, 1] + Rb[j, a, 2, ln] * jax[j, 2]
        for ln in range(LANES):
            cs[0, ln] = math.cos(q[j, ln])
            cs[1, ln] = math.sin(q[j, ln])
        t = jtype[j]  # shared by the lanes: one branch for all
        if t == 0:
            for a in range(3):
                for ln in range(LANES):
                    c1 = Rb[j, a, 1, ln]
                    c2 = Rb[j, a, 2, ln]
                    Rb[j, a, 1, ln] = cs[0, ln] * c1 + cs[1, ln] * c2
                    Rb[j, a, 2, ln] = -cs[1, ln] * c1 + cs[0, ln] * c2
        elif t == 1:
            for a in range(3):
                for ln in range(LANES):
                    c0 = Rb[j, a, 0, ln]
                    c2 = Rb[j, a, 2, ln]
                    Rb[j, a, 0, ln] = cs[0, ln] * c0 - cs[1, ln] * c2
                    Rb[j, a, 2, ln] = cs[1, ln] * c0 + cs[0, ln] * c2
        elif t == 2:
            for a in range(3):
                for ln in range(LANES):
                    c0 = Rb[j, a, 0, ln]
                    c1 = Rb[j, a, 1, ln]
                    Rb[j, a, 0, ln] = cs[0, ln] * c0 + cs[1, ln] * c1
                    Rb[j, a, 1, ln] = -cs[1, ln] * c0 + cs[0, ln] * c1
        else:
            x, y, w = jax[j, 0], jax[j, 1], jax[j, 2]
            for ln in range(LANES):
                c = cs[0, ln]
                s = cs[1, ln]
                C = 1.0 - c
                r00, r01, r02 = c + x * x * C, x * y * C - w * s, x * w * C + y * s
                r10, r11, r12 = y * x * C + w * s, c + y * y * C, y * w * C - x * s
                r20, r21, r22 = w * x * C - y * s, w * y * C + x * s, c + w * w * C
                for a in range(3):
                    c0 = Rb[j, a, 0, ln]
                    c1 = Rb[j, a, 1, ln]
                    c2 = Rb[j, a, 2, ln]
                    Rb[j, a, 0, ln] = c0 * r00 + c1 * r10 + c2 * r20
                    Rb[j, a, 1, ln] = c0 * r01 + c1 * r11 + c2 * r21
                    Rb[j, a, 2, ln] = c0 * r02 + c1 * r12 + c2 * r22
    m = nj - n
    for f in range(m + 2):
        j = n - 1 if f < 2 else n + f - 2
        for a in range(3):
            for ln in range(LANES):
                pts[f, a, ln] = o[j, a, ln] + (Rb[j, a, 0, ln] * frame_t[f, 0] + Rb[j, a, 1, ln] * frame_t[f, 1]
                                             + Rb[j, a, 2, ln] * frame_t[f, 2])
    for a in range(3):
        for b in range(3):
            for ln in range(LANES):
                R_e[a, b, ln] = (Rb[nj - 1, a, 0, ln] * frame_R[m + 1, 0, b]
                                 + Rb[nj - 1, a, 1, ln] * frame_R[m + 1, 1, b]
                                 + Rb[nj - 1, a, 2, ln] * frame_R[m + 1, 2, b])


@njit(**KERNEL)
def _orthonormalize_columns_lanes(V, d):
    """Modified Gram-Schmidt on the columns of each lane's square ``V`` (k, k, L); ``d`` (L,) scratch."""
    k = V.shape[0]
    for j in range(k):
        for i in range(j):
            for ln in range(LANES):
                d[ln] = 0.0
            for r in range(k):
                for ln in range(LANES):
                    d[ln] += V[r, i, ln] * V[r, j, ln]
            for r in range(k):
                for ln in range(LANES):
                    V[r, j, ln] -= d[ln] * V[r, i, ln]
        for ln in range(LANES):
            d[ln] = 0.0
        for r in range(k):
            for ln in range(LANES):
                d[ln] += V[r, j, ln] * V[r, j, ln]
        for ln in range(LANES):
            d[ln] = math.sqrt(d[ln])
        for r in range(k):
            for ln in range(LANES):
                V[r, j, ln] /= d[ln]


@njit(**KERNEL)
def sym_eig_warm_lanes(K, V, B, T, cs, rot):
    """:func:`.algebra.sym_eig_warm` per lane: ``K, V, B`` (k, k, L), ``T`` (>= k, >= k, L) scratch, ``cs``
    (2, L) scratch (each lane's rotation), ``rot`` (L,) int64 scratch.

    Every lane's basis ``V`` is its own warm start. The sweeps go on until every lane has converged; a lane that
    does not rotate at a pair (its test passed, or it has converged) gets the identity rotation ``c = 1, s = 0``,
    which leaves its values exactly as they are, so each lane ends where the scalar solver would.
    """
    k = K.shape[0]
    _orthonormalize_columns_lanes(V, cs[0])
    for r in range(k):  # T = K V
        for j in range(k):
            for ln in range(LANES):
                T[r, j, ln] = 0.0
            for col in range(k):
                for ln in range(LANES):
                    T[r, j, ln] += K[r, col, ln] * V[col, j, ln]
    for i in range(k):  # B = V^T T
        for j in range(k):
            for ln in range(LANES):
                B[i, j, ln] = 0.0
            for r in range(k):
                for ln in range(LANES):
                    B[i, j, ln] += V[r, i, ln] * T[r, j, ln]
    for i in range(k):
        for j in range(i + 1, k):
            for ln in range(LANES):
                avg = 0.5 * (B[i, j, ln] + B[j, i, ln])
                B[i, j, ln] = avg
                B[j, i, ln] = avg
    for _sweep in range(50):
        rotated = False
        for p in range(k - 1):
            for q in range(p + 1, k):
                any_lane = False
                for ln in range(LANES):
                    bpq = B[p, q, ln]
                    if abs(bpq) <= EPS * math.sqrt(abs(B[p, p, ln] * B[q, q, ln])) or bpq == 0.0:
                        cs[0, ln] = 1.0
                        cs[1, ln] = 0.0
                        rot[ln] = 0
                        continue
                    theta = (B[q, q, ln] - B[p, p, ln]) / (2.0 * bpq)
                    t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                    if theta < 0.0:
                        t = -t
                    c = 1.0 / math.sqrt(t * t + 1.0)
                    cs[0, ln] = c
                    cs[1, ln] = t * c
                    rot[ln] = 1
                    any_lane = True
                if not any_lane:
                    continue
                rotated = True
                for r in range(k):  # B <- B J
                    for ln in range(LANES):
                        brp = B[r, p, ln]
                        brq = B[r, q, ln]
                        B[r, p, ln] = cs[0, ln] * brp - cs[1, ln] * brq
                        B[r, q, ln] = cs[1, ln] * brp + cs[0, ln] * brq
                for r in range(k):  # B <- J^T B
                    for ln in range(LANES):
                        bpr = B[p, r, ln]
                        bqr = B[q, r, ln]
                        B[p, r, ln] = cs[0, ln] * bpr - cs[1, ln] * bqr
                        B[q, r, ln] = cs[1, ln] * bpr + cs[0, ln] * bqr
                for ln in range(LANES):
                    if rot[ln] == 1:
                        B[p, q, ln] = 0.0
                        B[q, p, ln] = 0.0
                for r in range(k):  # V <- V J
                    for ln in range(LANES):
                        vrp = V[r, p, ln]
                        vrq = V[r, q, ln]
                        V[r, p, ln] = cs[0, ln] * vrp - cs[1, ln] * vrq
                        V[r, q, ln] = cs[1, ln] * vrp + cs[0, ln] * vrq
        if not rotated:
            break


@njit(**KERNEL)
def chol_solve_lanes(S, b, bad):
    """:func:`.algebra.chol_solve_inplace` per lane: solve ``S x = b`` for each lane's symmetric positive definite
    ``S`` (6, 6, L), ``b`` (6, L) overwritten with ``x``; a lane with a non-positive pivot gets NaN (``bad`` (L,)
    int64 scratch)."""
    k = TASK
    for ln in range(LANES):
        bad[ln] = 0
    for j in range(k):
        for ln in range(LANES):
            d = S[j, j, ln]
            for r in range(j):
                d -= S[j, r, ln] * S[j, r, ln]
            if not d > 0.0:
                bad[ln] = 1
                d = 1.0  # keeps the lane finite until its result is replaced by NaN below
            S[j, j, ln] = math.sqrt(d)
        for i in range(j + 1, k):
            for ln in range(LANES):
                t = S[i, j, ln]
                for r in range(j):
                    t -= S[i, r, ln] * S[j, r, ln]
                S[i, j, ln] = t / S[j, j, ln]
    for i in range(k):
        for ln in range(LANES):
            s = b[i, ln]
            for r in range(i):
                s -= S[i, r, ln] * b[r, ln]
            b[i, ln] = s / S[i, i, ln]
    for i in range(k - 1, -1, -1):
        for ln in range(LANES):
            s = b[i, ln]
            for r in range(i + 1, k):
                s -= S[r, i, ln] * b[r, ln]
            b[i, ln] = s / S[i, i, ln]
    for ln in range(LANES):
        if bad[ln] == 1:
            for i in range(k):
                b[i, ln] = np.nan


@njit(**KERNEL)
def orientation_error_lanes(Rt, out):
    """:func:`.algebra.orientation_error_into` per lane: ``Rt`` (3, 3, L) -> ``out`` (3, L) (Shepperd's method;
    its branch is each lane's own)."""
    for ln in range(LANES):
        tr = Rt[0, 0, ln] + Rt[1, 1, ln] + Rt[2, 2, ln]
        if tr > 0:
            s = 2.0 * math.sqrt(tr + 1.0)
            x = (Rt[2, 1, ln] - Rt[1, 2, ln]) / s
            y = (Rt[0, 2, ln] - Rt[2, 0, ln]) / s
            z = (Rt[1, 0, ln] - Rt[0, 1, ln]) / s
            w = 0.25 * s
        elif Rt[0, 0, ln] > Rt[1, 1, ln] and Rt[0, 0, ln] > Rt[2, 2, ln]:
            s = 2.0 * math.sqrt(1.0 + Rt[0, 0, ln] - Rt[1, 1, ln] - Rt[2, 2, ln])
            x = 0.25 * s
            y = (Rt[0, 1, ln] + Rt[1, 0, ln]) / s
            z = (Rt[0, 2, ln] + Rt[2, 0, ln]) / s
            w = (Rt[2, 1, ln] - Rt[1, 2, ln]) / s
        elif Rt[1, 1, ln] > Rt[2, 2, ln]:
            s = 2.0 * math.sqrt(1.0 + Rt[1, 1, ln] - Rt[0, 0, ln] - Rt[2, 2, ln])
            x = (Rt[0, 1, ln] + Rt[1, 0, ln]) / s
            y = 0.25 * s
            z = (Rt[1, 2, ln] + Rt[2, 1, ln]) / s
            w = (Rt[0, 2, ln] - Rt[2, 0, ln]) / s
        else:
            s = 2.0 * math.sqrt(1.0 + Rt[2, 2, ln] - Rt[0, 0, ln] - Rt[1, 1, ln])
            x = (Rt[0, 2, ln] + Rt[2, 0, ln]) / s
            y = (Rt[1, 2, ln] + Rt[2, 1, ln]) / s
            z = 0.25 * s
            w = (Rt[1, 0, ln] - Rt[0, 1, ln]) / s
        nrm = math.sqrt(x * x + y * y + z * z + w * w)
        x /= nrm
        y /= nrm
        z /= nrm
        w /= nrm
        out[0, ln] = 2.0 * w * x
        out[1, ln] = 2.0 * w * y
        out[2, ln] = 2.0 * w * z
