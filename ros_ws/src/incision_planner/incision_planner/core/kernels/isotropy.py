"""The isotropy kappa(J_e) of eq 24 from the two extreme eigenvalues of ``J_e J_e^T`` (6 x 6), warm-started
across steps: :func:`isotropy_warm`.

Part of the fast engine's kernels (:mod:`.kernels`); arrays are float64 in the robot base frame.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .algebra import sym_eig_warm
from .options import EPS, KERNEL, TASK

# Acceptance of the refined extreme eigenvalues of J_e J_e^T: each certified within this relative error (so kappa
# within ~1e-11; the bench's equivalence bound on k_kappa is 1e-9).
_ISO_RELATIVE_ERROR = 1e-11
# Rounding slack of the gap bounds, relative to lambda_max (J J^T, the Frobenius norm and the eigenvalues of the
# last decomposition are each computed to ~1e-15 of it).
_ISO_SLACK = 1e-12
# Rows of the isotropy state ``ext`` (see isotropy_warm).
_EXT_MIN, _EXT_MAX, _EXT_SCRATCH, _EXT_K, _EXT_INNER = 0, 1, 2, 3, 3 + TASK
EXT_ROWS = 4 + TASK


@njit(**KERNEL)
def _rayleigh(K, V, iv, iy):
    """Rayleigh quotient ``rho = v^T K v`` of the unit ``v = V[iv]`` (6,) and the residual norm
    ``|K v - rho v|`` for ``K`` (6, 6) (row ``V[iy]`` scratch; rows by index, so that no view is taken)."""
    k = TASK
    rho = 0.0
    for a in range(k):
        s = 0.0
        for b in range(k):
            s += K[a, b] * V[iv, b]
        V[iy, a] = s
        rho += V[iv, a] * s
    res = 0.0
    for a in range(k):
        d = V[iy, a] - rho * V[iv, a]
        res += d * d
    return rho, math.sqrt(res)


@njit(**KERNEL)
def _inverse_iteration(K, V, iv, iy, S, piv):
    """Refine the unit ``v = V[iv]`` (6,) towards the eigenvector of the symmetric ``K`` (6, 6) nearest its
    Rayleigh quotient ``rho0``: two solves with ``K - rho0 I`` (one LU with partial pivoting in ``S`` (6, 6), row swaps
    in ``piv``). From the previous step's eigenvector (angle ``theta``) each solve multiplies the angle by
    ``~theta^2`` (``|lambda - rho0| / gap``), so from ``theta ~ 1e-4`` the result is the eigenvector to
    rounding (with the caller's Kato-Temple bound one solve was measured to certify as many steps, at no
    measurable saving: the LU dominates). Returns ``(rho, residual)`` of the refined ``v`` (:func:`_rayleigh`,
    row ``V[iy]`` its scratch)."""
    k = TASK
    rho, _ = _rayleigh(K, V, iv, iy)
    scale = 0.0
    for a in range(k):
        scale = max(scale, abs(K[a, a]))
        for b in range(k):
            S[a, b] = K[a, b]
        S[a, a] -= rho
    for c in range(k):
        p = c
        big = abs(S[c, c])
        for r in range(c + 1, k):
            if abs(S[r, c]) > big:
                big = abs(S[r, c])
                p = r
        piv[c] = p
        if p != c:
            for b in range(k):
                t = S[c, b]
                S[c, b] = S[p, b]
                S[p, b] = t
        if S[c, c] == 0.0:  # rho is an eigenvalue to working precision: the usual tiny pivot
            S[c, c] = EPS * scale
        for r in range(c + 1, k):
            f = S[r, c] / S[c, c]
            S[r, c] = f
            for b in range(c + 1, k):
                S[r, b] -= f * S[c, b]
    for _solve in range(2):
        for c in range(k):
            p = piv[c]
            if p != c:
                t = V[iv, c]
                V[iv, c] = V[iv, p]
                V[iv, p] = t
        for r in range(k):
            for c in range(r):
                V[iv, r] -= S[r, c] * V[iv, c]
        for r in range(k - 1, -1, -1):
            for c in range(r + 1, k):
                V[iv, r] -= S[r, c] * V[iv, c]
            V[iv, r] /= S[r, r]
        nrm = 0.0
        for a in range(k):
            nrm += V[iv, a] * V[iv, a]
        nrm = math.sqrt(nrm)
        for a in range(k):
            V[iv, a] /= nrm
    return _rayleigh(K, V, iv, iy)


@njit(**KERNEL)
def _kappa(lmin, lmax, cols):
    """``sigma_max / sigma_min`` from the extreme eigenvalues of ``J J^T``; ``inf`` below numpy's rank
    tolerance (``sigma_min <= sigma_max max(rows, cols) eps``), as ``metrics.isotropy``."""
    smax = math.sqrt(max(lmax, 0.0))
    smin = math.sqrt(max(lmin, 0.0))
    if smin <= smax * max(6, cols) * EPS:
        return np.inf
    return smax / smin


@njit(**KERNEL)
def isotropy_warm(Je, JJ, V6, B6, T6, ext, piv):
    """``kappa = sigma_max / sigma_min`` of ``J_e`` (6, nj) (eq 24) from the eigenvalues of ``J_e J_e^T``;
    ``inf`` below numpy's rank tolerance, as ``metrics.isotropy``.

    ``sigma_i^2`` are the eigenvalues of the symmetric ``K = J_e J_e^T`` (6, 6) (``J = U S V^T`` gives
    ``J J^T = U S^2 U^T``), so ``kappa = sqrt(lambda_max / lambda_min)``: only the two extreme eigenvalues are
    needed. They are refined from the previous step's extreme eigenvectors by :func:`_inverse_iteration`
    (Rayleigh quotients ``rho``, residuals ``r``) and certified without another factorisation:

    * Weyl: every eigenvalue of ``K`` is within ``e = |K - K_d|_F`` of the same eigenvalue of ``K_d``, the matrix
      of the last full decomposition, so ``lambda_2 >= beta = lambda_2(K_d) - e`` and
      ``lambda_5 <= alpha = lambda_5(K_d) + e``;
    * Kato-Temple: with ``rho_min < beta``, ``rho_min - r_min^2 / (beta - rho_min) <= lambda_min <= rho_min``
      (and ``lambda_max`` likewise below ``rho_max + r_max^2 / (rho_max - alpha)``).

    Accepted when both bounds are within ``_ISO_RELATIVE_ERROR`` (relative) of ``rho``; otherwise (first step,
    eigenvalues near a crossing, the matrix drifted by the gap since ``K_d``) the full warm-started Jacobi
    decomposition (``V6`` (6, 6) its basis, ``B6``, ``T6`` scratch) gives them and becomes the new ``K_d``.

    ``ext`` (``EXT_ROWS``, 6) is the state carried from step to step (all NaN before the first call): rows 0 and
    1 the extreme eigenvectors, row 2 scratch, rows 3-8 ``K_d``, row 9 ``lambda_2(K_d), lambda_5(K_d)``.
    ``piv`` (6,) int is scratch.

    Returns ``(kappa, refined)``: ``refined`` is True when the refinement was accepted (no decomposition).
    """
    nj = Je.shape[1]
    for a in range(6):
        for b in range(a, 6):
            s = 0.0
            for c in range(nj):
                s += Je[a, c] * Je[b, c]
            JJ[a, b] = s
            JJ[b, a] = s
    if not math.isnan(ext[_EXT_MIN, 0]):
        lmin, rmin = _inverse_iteration(JJ, ext, _EXT_MIN, _EXT_SCRATCH, T6, piv)
        lmax, rmax = _inverse_iteration(JJ, ext, _EXT_MAX, _EXT_SCRATCH, T6, piv)
        drift = 0.0
        for a in range(6):
            for b in range(6):
                d = JJ[a, b] - ext[_EXT_K + a, b]
                drift += d * d
        drift = math.sqrt(drift) + _ISO_SLACK * abs(lmax)
        beta = ext[_EXT_INNER, 0] - drift
        alpha = ext[_EXT_INNER, 1] + drift
        # written so that NaN fails every test
        if (0.0 < lmin < beta and lmax > alpha
                and rmin * rmin <= _ISO_RELATIVE_ERROR * lmin * (beta - lmin)
                and rmax * rmax <= _ISO_RELATIVE_ERROR * lmax * (lmax - alpha)):
            return _kappa(lmin, lmax, nj), True
    sym_eig_warm(JJ, V6, B6, T6, TASK)
    imin = 0
    imax = 0
    for a in range(1, 6):
        if B6[a, a] > B6[imax, imax]:
            imax = a
        if B6[a, a] < B6[imin, imin]:
            imin = a
    inner_min = np.inf  # lambda_2: the smallest of the others
    inner_max = -np.inf  # lambda_5: the largest of the others
    for a in range(6):
        if a != imin:
            inner_min = min(inner_min, B6[a, a])
        if a != imax:
            inner_max = max(inner_max, B6[a, a])
        ext[_EXT_MIN, a] = V6[a, imin]
        ext[_EXT_MAX, a] = V6[a, imax]
        for b in range(6):
            ext[_EXT_K + a, b] = JJ[a, b]
    ext[_EXT_INNER, 0] = inner_min
    ext[_EXT_INNER, 1] = inner_max
    return _kappa(B6[imin, imin], B6[imax, imax], nj), False
