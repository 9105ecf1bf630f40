"""The isotropy kappa(J_e) of eq 24 from the two extreme eigenvalues of ``J_e J_e^T`` (6 x 6), warm-started
across steps: :func:`isotropy_warm`.

Part of the fast engine's kernels (:mod:`.kernels`); arrays are float64 in the robot base frame.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .algebra import cholesky_lower_inplace, sym_eig_warm
from .options import EPS, KERNEL, TASK

# Acceptance bounds of the refined extreme eigenvalues of J_e J_e^T (relative): the residual bound gives an
# eigenvalue within 1e-11 of each, the definiteness checks that none lies 1e-10 beyond them, so kappa is within
# ~1e-10 of the exact one (the bench's equivalence bound on k_kappa is 1e-9). Beyond kappa ~ 100 the rounding of
# J_e J_e^T itself exceeds the residual bound and every step takes the full decomposition (same result, slower).
_ISO_RESIDUAL = 1e-11
_ISO_MARGIN = 1e-10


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
    rounding (one solve leaves a residual ~``theta^3 gap``, above the caller's bound: measured, it never
    passes). Returns ``(rho, residual)`` of the refined
    ``v`` (:func:`_rayleigh`, row ``V[iy]`` its scratch)."""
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
def _shift_is_definite(K, shift, sign, S):
    """True when ``sign (K - shift I)`` (6, 6) is positive definite (its Cholesky factorisation in ``S``
    succeeds)."""
    k = TASK
    for a in range(k):
        for b in range(k):
            S[a, b] = sign * K[a, b]
        S[a, a] -= sign * shift
    return cholesky_lower_inplace(S)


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

    ``sigma_i^2`` are the eigenvalues of the symmetric ``J_e J_e^T`` (6, 6) (``J = U S V^T`` gives
    ``J J^T = U S^2 U^T``), so ``kappa = sqrt(lambda_max / lambda_min)``: only the two extreme eigenvalues are
    needed. They are refined from the previous step's extreme eigenvectors (``ext[0]``, ``ext[1]`` (6,);
    NaN before the first call) by :func:`_inverse_iteration` and accepted when (a) each residual is below
    ``_ISO_RESIDUAL`` relative (an eigenvalue that close exists) and (b) ``J J^T - lambda_min (1 - m) I`` and
    ``lambda_max (1 + m) I - J J^T`` are positive definite (``m = _ISO_MARGIN``: no eigenvalue beyond them).
    Otherwise (first step, an eigenvalue crossing, near-singular ``J_e``) the full warm-started Jacobi
    decomposition (``V6`` (6, 6) its basis, ``B6``, ``T6`` scratch) gives them and the new extreme vectors.
    ``ext[2]`` (6,) and ``piv`` (6,) int are scratch.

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
    if not math.isnan(ext[0, 0]):
        lmin, rmin = _inverse_iteration(JJ, ext, 0, 2, T6, piv)
        lmax, rmax = _inverse_iteration(JJ, ext, 1, 2, T6, piv)
        if (lmin > 0.0 and rmin <= _ISO_RESIDUAL * lmin and rmax <= _ISO_RESIDUAL * lmax
                and _shift_is_definite(JJ, lmin * (1.0 - _ISO_MARGIN), 1.0, T6)
                and _shift_is_definite(JJ, lmax * (1.0 + _ISO_MARGIN), -1.0, T6)):
            return _kappa(lmin, lmax, nj), True
    sym_eig_warm(JJ, V6, B6, T6, TASK)
    imin = 0
    imax = 0
    for a in range(1, 6):
        if B6[a, a] > B6[imax, imax]:
            imax = a
        if B6[a, a] < B6[imin, imin]:
            imin = a
    for a in range(6):
        ext[0, a] = V6[a, imin]
        ext[1, a] = V6[a, imax]
    return _kappa(B6[imin, imin], B6[imax, imax], nj), False
