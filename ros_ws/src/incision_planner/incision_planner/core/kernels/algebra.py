"""Small dense algebra on preallocated arrays: cross products, Gram-Schmidt, a warm-started symmetric
eigen-decomposition, Cholesky factor and solve, the orientation error of a rotation.

Part of the fast engine's kernels (:mod:`.kernels`); arrays are float64 in the robot base frame.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .options import EPS, KERNEL, TASK


# ------------------------------------------------------------------------------------------ small algebra
@njit(**KERNEL, inline="always")
def cross_into(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(**KERNEL, inline="always")
def _orthonormalize_columns(V, k):
    """Modified Gram-Schmidt on the columns of the square ``V`` (k, k) (keeps a warm-started eigenbasis orthogonal)."""
    for j in range(k):
        for i in range(j):
            d = 0.0
            for r in range(k):
                d += V[r, i] * V[r, j]
            for r in range(k):
                V[r, j] -= d * V[r, i]
        nrm = 0.0
        for r in range(k):
            nrm += V[r, j] * V[r, j]
        nrm = math.sqrt(nrm)
        for r in range(k):
            V[r, j] /= nrm


@njit(**KERNEL, inline="always")
def sym_eig_warm(K, V, B, T, k):
    """Eigen-decomposition of the symmetric ``K`` (k, k) by cyclic Jacobi, warm-started from the basis ``V``.

    ``V`` (k, k, orthonormal columns) is the previous step's eigenbasis on entry and this one's on exit;
    ``B`` (k, k) is scratch and holds ``V^T K V`` (diagonal to working precision) on exit; ``T`` (>= k, >= k)
    is scratch (the caller's, so that a step allocates nothing). The stopping rule
    ``|b_pq| <= eps sqrt(|b_pp b_qq|)`` gives every eigenvalue of a positive definite ``K`` to high relative
    accuracy (so ``kappa`` and ``(M M^T)^{-1/2}`` match the reference's SVD to ~1e-15).
    ``k`` is the size (an argument, not ``K.shape[0]``): inlined into its callers, whose ``k`` is a constant of
    the compiled code (``TASK``, or ``n - 2`` for a literal ``n``), the loops get constant trip counts.
    """
    _orthonormalize_columns(V, k)
    # B = V^T (K V), T = K V
    for r in range(k):
        for j in range(k):
            t = 0.0
            for col in range(k):
                t += K[r, col] * V[col, j]
            T[r, j] = t
    for i in range(k):
        for j in range(k):
            s = 0.0
            for r in range(k):
                s += V[r, i] * T[r, j]
            B[i, j] = s
    for i in range(k):
        for j in range(i + 1, k):
            avg = 0.5 * (B[i, j] + B[j, i])
            B[i, j] = avg
            B[j, i] = avg
    for _sweep in range(50):
        rotated = False
        for p in range(k - 1):
            for q in range(p + 1, k):
                bpq = B[p, q]
                if abs(bpq) <= EPS * math.sqrt(abs(B[p, p] * B[q, q])) or bpq == 0.0:
                    continue
                rotated = True
                theta = (B[q, q] - B[p, p]) / (2.0 * bpq)
                t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for r in range(k):  # B <- B J
                    brp = B[r, p]
                    brq = B[r, q]
                    B[r, p] = c * brp - s * brq
                    B[r, q] = s * brp + c * brq
                for r in range(k):  # B <- J^T B
                    bpr = B[p, r]
                    bqr = B[q, r]
                    B[p, r] = c * bpr - s * bqr
                    B[q, r] = s * bpr + c * bqr
                B[p, q] = 0.0
                B[q, p] = 0.0
                for r in range(k):  # V <- V J
                    vrp = V[r, p]
                    vrq = V[r, q]
                    V[r, p] = c * vrp - s * vrq
                    V[r, q] = s * vrp + c * vrq
        if not rotated:
            break


@njit(**KERNEL)
def cholesky_lower_inplace(S):
    """The lower Cholesky factor L of a symmetric ``S`` (6, 6) (``TASK``), ``S = L L^T``, written over S's
    lower triangle (the strict upper triangle is left as it was); False (S partly overwritten) when a pivot is
    not positive."""
    k = TASK
    for j in range(k):
        d = S[j, j]
        for r in range(j):
            d -= S[j, r] * S[j, r]
        if not d > 0.0:
            return False
        d = math.sqrt(d)
        S[j, j] = d
        for i in range(j + 1, k):
            t = S[i, j]
            for r in range(j):
                t -= S[i, r] * S[j, r]
            S[i, j] = t / d
    return True


@njit(**KERNEL)
def chol_solve_inplace(S, b):
    """Solve ``S x = b`` for a symmetric positive definite ``S`` (6, 6) by Cholesky; ``S`` and ``b`` (6,) are
    overwritten (``b`` with ``x``). A non-positive pivot gives NaN, which the caller reports as non-finite."""
    k = TASK
    if not cholesky_lower_inplace(S):
        for i in range(k):
            b[i] = np.nan
        return
    for i in range(k):
        s = b[i]
        for r in range(i):
            s -= S[i, r] * b[r]
        b[i] = s / S[i, i]
    for i in range(k - 1, -1, -1):
        s = b[i]
        for r in range(i + 1, k):
            s -= S[r, i] * b[r]
        b[i] = s / S[i, i]


@njit(**KERNEL)
def orientation_error_into(Rt, out):
    """``e_q = 2 n e`` of the unit quaternion of ``Rt`` (3, 3) (Shepperd's method, as linalg.matrix_to_quat)."""
    tr = Rt[0, 0] + Rt[1, 1] + Rt[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        x = (Rt[2, 1] - Rt[1, 2]) / s
        y = (Rt[0, 2] - Rt[2, 0]) / s
        z = (Rt[1, 0] - Rt[0, 1]) / s
        w = 0.25 * s
    elif Rt[0, 0] > Rt[1, 1] and Rt[0, 0] > Rt[2, 2]:
        s = 2.0 * math.sqrt(1.0 + Rt[0, 0] - Rt[1, 1] - Rt[2, 2])
        x = 0.25 * s
        y = (Rt[0, 1] + Rt[1, 0]) / s
        z = (Rt[0, 2] + Rt[2, 0]) / s
        w = (Rt[2, 1] - Rt[1, 2]) / s
    elif Rt[1, 1] > Rt[2, 2]:
        s = 2.0 * math.sqrt(1.0 + Rt[1, 1] - Rt[0, 0] - Rt[2, 2])
        x = (Rt[0, 1] + Rt[1, 0]) / s
        y = 0.25 * s
        z = (Rt[1, 2] + Rt[2, 1]) / s
        w = (Rt[0, 2] - Rt[2, 0]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + Rt[2, 2] - Rt[0, 0] - Rt[1, 1])
        x = (Rt[0, 2] + Rt[2, 0]) / s
        y = (Rt[1, 2] + Rt[2, 1]) / s
        z = 0.25 * s
        w = (Rt[1, 0] - Rt[0, 1]) / s
    nrm = math.sqrt(x * x + y * y + z * z + w * w)
    x /= nrm
    y /= nrm
    z /= nrm
    w /= nrm
    out[0] = 2.0 * w * x  # invariant under q -> -q, so the w >= 0 flip of the reference is not needed
    out[1] = 2.0 * w * y
    out[2] = 2.0 * w * z
