"""Compiled (numba) kernels of the fast rollout engine; the Python API and the method are in :mod:`.fast`.

Everything here works on plain float64 arrays in the robot base frame {0} (metres, radians, seconds):

* ``kinematics``: forward kinematics of the serial chain (arm + tool joints) from the joint placements of the
  Pinocchio model, and the geometric Jacobian columns ``[z_i x (p - o_i); z_i]``;
* ``eval_step``: one evaluation of the admittance model (eqs 7-15) with analytic time derivatives;
* a bounding-volume hierarchy over the forbidden cloud and the culled repulsion of eqs 18-21;
* ``rollout``: the whole per-step loop of one candidate, in the order of ``rollout.simulate_candidate``.

Joint vector layout as in the reference: ``q = [q_k (n arm joints), q_a (m tool joints)]``.
"""

from __future__ import annotations

import math
from typing import Literal, TypedDict

import numpy as np
from numba import njit

# Status codes written by ``rollout`` into ``info[I_STATUS]`` (mapped to rollout.Outcome by fast.py).
ST_FEASIBLE = 0
ST_PENETRATION = 1
ST_NONFINITE = 2
ST_TRACKING = 3
ST_SINGULAR = 4

# info vector written by ``rollout``
I_STATUS, I_DONE, I_MAX_RCM, I_MAX_TIP, I_MAX_ORIENT, I_MIN_DIST, I_MIN_LINK, I_BREAK_TIP, I_BREAK_RCM, \
    I_REFRESHES, I_FALLBACK, I_VISITS = range(12)
INFO_SIZE = 12

_EPS = 2.220446049250313e-16
# Rows of J_e: the size of the task-space matrices (J_l J_l^T, J_e J_e^T). Their kernels loop to this constant
# rather than to ``shape[0]`` so that LLVM unrolls and vectorises the loops (the same operations in the same
# order, so the same results): measured, isotropy_warm 4.1 -> 1.9 us per call.
_TASK = 6

#: Compiler options of every kernel, measured on the built-in scene (interleaved runs of 6 candidates): 11.9-19.9
#: against 12.8-23.1 us per step, 7-25% less in each pair.
#: * fastmath without "nnan" and "ninf": fused multiply-adds, re-associated (so vectorised) sums, reciprocals,
#:   no signed zeros. NaN and Inf keep their meaning: the exclusion rules test ``math.isfinite``. The results
#:   move by rounding only (the engines' agreement is tested at 1e-6 relative; they differ by ~1e-10).
#: * error_model "numpy": a division by zero gives inf or NaN, which those rules exclude, instead of a check
#:   and a Python exception on every division.
class _KernelOptions(TypedDict):
    cache: bool
    error_model: Literal["python", "numpy"]
    fastmath: set[str]


_KERNEL: _KernelOptions = {"cache": True, "error_model": "numpy", "fastmath": {"contract", "reassoc", "nsz", "arcp"}}


# ------------------------------------------------------------------------------------------ small algebra
@njit(**_KERNEL, inline="always")
def _cross_into(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(**_KERNEL)
def _orthonormalize_columns(V):
    """Modified Gram-Schmidt on the columns of the square ``V`` (keeps a warm-started eigenbasis orthogonal)."""
    k = V.shape[0]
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


@njit(**_KERNEL)
def sym_eig_warm(K, V, B, T):
    """Eigen-decomposition of the symmetric ``K`` (k, k) by cyclic Jacobi, warm-started from the basis ``V``.

    ``V`` (k, k, orthonormal columns) is the previous step's eigenbasis on entry and this one's on exit;
    ``B`` (k, k) is scratch and holds ``V^T K V`` (diagonal to working precision) on exit; ``T`` (>= k, >= k)
    is scratch (the caller's, so that a step allocates nothing). The stopping rule
    ``|b_pq| <= eps sqrt(|b_pp b_qq|)`` gives every eigenvalue of a positive definite ``K`` to high relative
    accuracy (so ``kappa`` and ``(M M^T)^{-1/2}`` match the reference's SVD to ~1e-15).
    """
    k = K.shape[0]
    _orthonormalize_columns(V)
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
                if abs(bpq) <= _EPS * math.sqrt(abs(B[p, p] * B[q, q])) or bpq == 0.0:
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


@njit(**_KERNEL)
def cholesky_lower_inplace(S):
    """The lower Cholesky factor L of a symmetric ``S`` (6, 6) (``_TASK``), ``S = L L^T``, written over S's
    lower triangle (the strict upper triangle is left as it was); False (S partly overwritten) when a pivot is
    not positive."""
    k = _TASK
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


@njit(**_KERNEL)
def chol_solve_inplace(S, b):
    """Solve ``S x = b`` for a symmetric positive definite ``S`` (6, 6) by Cholesky; ``S`` and ``b`` (6,) are
    overwritten (``b`` with ``x``). A non-positive pivot gives NaN, which the caller reports as non-finite."""
    k = _TASK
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


@njit(**_KERNEL)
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


# --------------------------------------------------------------------------------------------- kinematics
@njit(**_KERNEL)
def kinematics(q, jR, jt, jax, jtype, n, frame_R, frame_t, o, z, Rb, pts, R_e):
    """Forward kinematics of the serial chain.

    Parameters
    ----------
    q : (nj,) joint positions, nj = n + m.
    jR, jt : (nj, 3, 3), (nj, 3) placement of joint j in its parent joint frame (Pinocchio jointPlacements).
    jax : (nj, 3) unit joint axis in the joint frame; jtype : (nj,) 0/1/2 = x/y/z axis, 3 = general axis.
    n : number of arm joints (the wrist and the shaft end hang on joint n-1, link k's end on joint n+k-1).
    frame_R, frame_t : (m + 2, 3, 3), (m + 2, 3) placements of [wrist, shaft end, link 1 end .. link m end]
        in their parent joint frames.

    Outputs (written in place, base frame)
    --------------------------------------
    o : (nj, 3) joint origins;  z : (nj, 3) joint axes;  Rb : (nj, 3, 3) joint frame orientations.
    pts : (m + 2, 3) [p_w, p_s, p_1, ..., p_m = p_e];  R_e : (3, 3) tip orientation.
    The wrist orientation is ``Rb[n - 1] @ frame_R[0]``.
    """
    nj = q.shape[0]
    for j in range(nj):
        # parent frame
        if j == 0:
            for a in range(3):
                o[j, a] = jt[j, a]
                for b in range(3):
                    Rb[j, a, b] = jR[j, a, b]
        else:
            for a in range(3):
                s = 0.0
                for b in range(3):
                    s += Rb[j - 1, a, b] * jt[j, b]
                o[j, a] = o[j - 1, a] + s
            for a in range(3):
                for b in range(3):
                    s = 0.0
                    for inner in range(3):
                        s += Rb[j - 1, a, inner] * jR[j, inner, b]
                    Rb[j, a, b] = s
        # axis in the base frame (unchanged by the joint's own rotation)
        for a in range(3):
            z[j, a] = Rb[j, a, 0] * jax[j, 0] + Rb[j, a, 1] * jax[j, 1] + Rb[j, a, 2] * jax[j, 2]
        # joint rotation, right-multiplied
        c = math.cos(q[j])
        s = math.sin(q[j])
        t = jtype[j]
        if t == 0:
            for a in range(3):
                c1 = Rb[j, a, 1]
                c2 = Rb[j, a, 2]
                Rb[j, a, 1] = c * c1 + s * c2
                Rb[j, a, 2] = -s * c1 + c * c2
        elif t == 1:
            for a in range(3):
                c0 = Rb[j, a, 0]
                c2 = Rb[j, a, 2]
                Rb[j, a, 0] = c * c0 - s * c2
                Rb[j, a, 2] = s * c0 + c * c2
        elif t == 2:
            for a in range(3):
                c0 = Rb[j, a, 0]
                c1 = Rb[j, a, 1]
                Rb[j, a, 0] = c * c0 + s * c1
                Rb[j, a, 1] = -s * c0 + c * c1
        else:
            x, y, w = jax[j, 0], jax[j, 1], jax[j, 2]
            C = 1.0 - c
            r00, r01, r02 = c + x * x * C, x * y * C - w * s, x * w * C + y * s
            r10, r11, r12 = y * x * C + w * s, c + y * y * C, y * w * C - x * s
            r20, r21, r22 = w * x * C - y * s, w * y * C + x * s, c + w * w * C
            for a in range(3):
                c0 = Rb[j, a, 0]
                c1 = Rb[j, a, 1]
                c2 = Rb[j, a, 2]
                Rb[j, a, 0] = c0 * r00 + c1 * r10 + c2 * r20
                Rb[j, a, 1] = c0 * r01 + c1 * r11 + c2 * r21
                Rb[j, a, 2] = c0 * r02 + c1 * r12 + c2 * r22
    m = nj - n
    for f in range(m + 2):
        j = n - 1 if f < 2 else n + f - 2
        for a in range(3):
            s = 0.0
            for b in range(3):
                s += Rb[j, a, b] * frame_t[f, b]
            pts[f, a] = o[j, a] + s
    for a in range(3):
        for b in range(3):
            s = 0.0
            for c2 in range(3):
                s += Rb[nj - 1, a, c2] * frame_R[m + 1, c2, b]
            R_e[a, b] = s


# ------------------------------------------------------------------------------------- admittance (7-15)
@njit(**_KERNEL)
def eval_step(q, qd, des, phi, p_c, Z0, gains, jR, jt, jax, jtype, n, frame_R, frame_t, W, out):
    """The admittance model at ``(q, qd)`` for the desired state ``des[phi]`` (``des`` (N, 24)): eqs 7-15.

    Same quantities as ``AdmittanceModel.step`` with ``A_dot``, ``Z_dot`` and ``J_l_dot`` analytic:

    * geometric Jacobian rates ``d/dt [z_i x (p - o_i); z_i] = [zd_i x (p - o_i) + z_i x (pd - od_i); zd_i]``
      with ``zd_i = w_{i-1} x z_i`` and ``od_i = od_{i-1} + w_{i-1} x (o_i - o_{i-1})``;
    * ``A[l, i] = b_l . (z_i x (p_c - o_i))`` (``b = y_w, z_w``), differentiated the same way;
    * ``Z = (M M^T)^{-1/2} M`` with ``M = Z0 (I - A^+ A)``; ``Z_dot = Omega Z - Z A_dot^T A^{+T}`` where the skew
      ``Omega`` solves ``H Omega + Omega H = X^T - X``, ``H = (M M^T)^{1/2}``, ``X = Z0 A^+ A_dot Z^T``.

    ``W`` is the tuple of work arrays of :func:`make_workspace`; ``out`` (nj,) receives ``qddot``; the shaft
    axis ``x_w`` is left in the last three entries of ``W[33]``.
    Returns (RCM error, tip error norm, orientation error norm).
    """
    (o, z, Rb, pts, R_e, Je, Jed, A, Ad, G, Ap, ZAp, M, K, Wv, Bk, Zm, Zd, X, Om, Jl, S6, rhs, u, od, w,
     zd, vec, Rt, eq, h1, h2, nu1, tmp) = W
    a_g, k1, k2, d1, d2 = gains[0], gains[1], gains[2], gains[3], gains[4]
    nj = q.shape[0]
    m = nj - n
    r = n - 2
    kinematics(q, jR, jt, jax, jtype, n, frame_R, frame_t, o, z, Rb, pts, R_e)
    pe0, pe1, pe2 = pts[m + 1, 0], pts[m + 1, 1], pts[m + 1, 2]
    # wrist orientation R_w = Rb[n-1] @ frame_R[0] (in Rt, free until R~ below); B = [y_w z_w]
    for a in range(3):
        for b in range(3):
            s = 0.0
            for c in range(3):
                s += Rb[n - 1, a, c] * frame_R[0, c, b]
            Rt[a, b] = s
    y0, y1, y2 = Rt[0, 1], Rt[1, 1], Rt[2, 1]
    z0, z1, z2 = Rt[0, 2], Rt[1, 2], Rt[2, 2]
    x0, x1, x2 = Rt[0, 0], Rt[1, 0], Rt[2, 0]

    # velocities of the joint frames (recursive): w = angular velocity of body j, od = velocity of o_j
    for j in range(nj):
        if j == 0:
            od[0, 0] = 0.0
            od[0, 1] = 0.0
            od[0, 2] = 0.0
            zd[0, 0] = 0.0
            zd[0, 1] = 0.0
            zd[0, 2] = 0.0
            for a in range(3):
                w[0, a] = z[0, a] * qd[0]
        else:
            wx, wy, wz = w[j - 1, 0], w[j - 1, 1], w[j - 1, 2]
            dx = o[j, 0] - o[j - 1, 0]
            dy = o[j, 1] - o[j - 1, 1]
            dz = o[j, 2] - o[j - 1, 2]
            cx, cy, cz = _cross_into(wx, wy, wz, dx, dy, dz)
            od[j, 0] = od[j - 1, 0] + cx
            od[j, 1] = od[j - 1, 1] + cy
            od[j, 2] = od[j - 1, 2] + cz
            cx, cy, cz = _cross_into(wx, wy, wz, z[j, 0], z[j, 1], z[j, 2])
            zd[j, 0] = cx
            zd[j, 1] = cy
            zd[j, 2] = cz
            for a in range(3):
                w[j, a] = w[j - 1, a] + z[j, a] * qd[j]
    # tip Jacobian J_e (6, nj) and V_e (in vec)
    for a in range(6):
        vec[a] = 0.0
    for i in range(nj):
        cx, cy, cz = _cross_into(z[i, 0], z[i, 1], z[i, 2], pe0 - o[i, 0], pe1 - o[i, 1], pe2 - o[i, 2])
        Je[0, i] = cx
        Je[1, i] = cy
        Je[2, i] = cz
        Je[3, i] = z[i, 0]
        Je[4, i] = z[i, 1]
        Je[5, i] = z[i, 2]
        for a in range(6):
            vec[a] += Je[a, i] * qd[i]
    ped0, ped1, ped2 = vec[0], vec[1], vec[2]
    for i in range(nj):
        ax, ay, az = _cross_into(zd[i, 0], zd[i, 1], zd[i, 2], pe0 - o[i, 0], pe1 - o[i, 1], pe2 - o[i, 2])
        bx, by, bz = _cross_into(z[i, 0], z[i, 1], z[i, 2], ped0 - od[i, 0], ped1 - od[i, 1], ped2 - od[i, 2])
        Jed[0, i] = ax + bx
        Jed[1, i] = ay + by
        Jed[2, i] = az + bz
        Jed[3, i] = zd[i, 0]
        Jed[4, i] = zd[i, 1]
        Jed[5, i] = zd[i, 2]

    # constraint (eq 7): x_c, A, A_dot
    ps0, ps1, ps2 = pts[1, 0], pts[1, 1], pts[1, 2]
    xc0 = y0 * (ps0 - p_c[0]) + y1 * (ps1 - p_c[1]) + y2 * (ps2 - p_c[2])
    xc1 = z0 * (ps0 - p_c[0]) + z1 * (ps1 - p_c[1]) + z2 * (ps2 - p_c[2])
    ww0, ww1, ww2 = w[n - 1, 0], w[n - 1, 1], w[n - 1, 2]  # wrist angular velocity
    yd0, yd1, yd2 = _cross_into(ww0, ww1, ww2, y0, y1, y2)
    zd0, zd1, zd2 = _cross_into(ww0, ww1, ww2, z0, z1, z2)
    for i in range(n):
        ex, ey, ez = p_c[0] - o[i, 0], p_c[1] - o[i, 1], p_c[2] - o[i, 2]
        cx, cy, cz = _cross_into(z[i, 0], z[i, 1], z[i, 2], ex, ey, ez)
        A[0, i] = y0 * cx + y1 * cy + y2 * cz
        A[1, i] = z0 * cx + z1 * cy + z2 * cz
        # d/dt (z_i x (p_c - o_i)) = zd_i x (p_c - o_i) - z_i x od_i
        ax, ay, az = _cross_into(zd[i, 0], zd[i, 1], zd[i, 2], ex, ey, ez)
        bx, by, bz = _cross_into(z[i, 0], z[i, 1], z[i, 2], od[i, 0], od[i, 1], od[i, 2])
        ax -= bx
        ay -= by
        az -= bz
        Ad[0, i] = yd0 * cx + yd1 * cy + yd2 * cz + y0 * ax + y1 * ay + y2 * az
        Ad[1, i] = zd0 * cx + zd1 * cy + zd2 * cz + z0 * ax + z1 * ay + z2 * az
    # G = (A A^T)^-1, A^+ = A^T G (n, 2)
    g00 = 0.0
    g01 = 0.0
    g11 = 0.0
    for i in range(n):
        g00 += A[0, i] * A[0, i]
        g01 += A[0, i] * A[1, i]
        g11 += A[1, i] * A[1, i]
    det = g00 * g11 - g01 * g01
    G[0, 0] = g11 / det
    G[1, 1] = g00 / det
    G[0, 1] = -g01 / det
    G[1, 0] = -g01 / det
    for i in range(n):
        Ap[i, 0] = A[0, i] * G[0, 0] + A[1, i] * G[1, 0]
        Ap[i, 1] = A[0, i] * G[0, 1] + A[1, i] * G[1, 1]
    # M = Z0 (I - A^+ A) = Z0 - (Z0 A^+) A (r, n), without forming the (n, n) projector; K = M M^T;
    # eigenbasis (warm) -> H^{-1/2} and Z
    for i in range(r):
        zap0 = 0.0
        zap1 = 0.0
        for c in range(n):
            zap0 += Z0[i, c] * Ap[c, 0]
            zap1 += Z0[i, c] * Ap[c, 1]
        ZAp[i, 0] = zap0
        ZAp[i, 1] = zap1
        for j in range(n):
            M[i, j] = Z0[i, j] - zap0 * A[0, j] - zap1 * A[1, j]
    for i in range(r):
        for j in range(i, r):
            s = 0.0
            for c in range(n):
                s += M[i, c] * M[j, c]
            K[i, j] = s
            K[j, i] = s
    sym_eig_warm(K, Wv, Bk, X)  # X is free until below
    for a in range(r):
        tmp[a] = math.sqrt(Bk[a, a])  # tmp[:r]: the singular values of M
    # Zm = W diag(1/s) W^T M
    for a in range(r):
        for j in range(n):
            s = 0.0
            for c in range(r):
                s += Wv[c, a] * M[c, j]
            X[a, j] = s / tmp[a]  # X used as scratch (r, n) here
    for i in range(r):
        for j in range(n):
            s = 0.0
            for a in range(r):
                s += Wv[i, a] * X[a, j]
            Zm[i, j] = s
    # X = Z0 A^+ A_dot Z^T (r, r):  first T = A_dot Z^T (2, r) (T[l, a] in tmp[r + l r + a]), then Z0 A^+ T
    for l_ in range(2):
        for a in range(r):
            s = 0.0
            for c in range(n):
                s += Ad[l_, c] * Zm[a, c]
            tmp[r + l_ * r + a] = s  # T[l, a]
    for i in range(r):
        for a in range(r):
            X[i, a] = ZAp[i, 0] * tmp[r + a] + ZAp[i, 1] * tmp[2 * r + a]
    # Omega in the eigenbasis: Om' = W^T (X^T - X) W / (s_a + s_b), then Om = W Om' W^T
    for i in range(r):  # Om <- (X^T - X) W
        for b in range(r):
            s = 0.0
            for j in range(r):
                s += (X[j, i] - X[i, j]) * Wv[j, b]
            Om[i, b] = s
    for a in range(r):  # Om' is skew: its upper triangle
        Bk[a, a] = 0.0
        for b in range(a + 1, r):
            s = 0.0
            for i in range(r):
                s += Wv[i, a] * Om[i, b]
            s /= tmp[a] + tmp[b]
            Bk[a, b] = s
            Bk[b, a] = -s
    for a in range(r):  # X[:, :r] <- Om' W^T (X is free now)
        for j in range(r):
            s = 0.0
            for b in range(r):
                s += Bk[a, b] * Wv[j, b]
            X[a, j] = s
    for i in range(r):  # Om = W Om' W^T is skew: its upper triangle
        Om[i, i] = 0.0
        for j in range(i + 1, r):
            s = 0.0
            for a in range(r):
                s += Wv[i, a] * X[a, j]
            Om[i, j] = s
            Om[j, i] = -s
    # Z_dot = Om Z - (Z A_dot^T) A^{+T}, with Z A_dot^T (r, 2) formed once (ZAp is free now)
    for i in range(r):
        s0 = 0.0
        s1 = 0.0
        for c in range(n):
            s0 += Zm[i, c] * Ad[0, c]
            s1 += Zm[i, c] * Ad[1, c]
        ZAp[i, 0] = s0
        ZAp[i, 1] = s1
    for i in range(r):
        for j in range(n):
            s = -(ZAp[i, 0] * Ap[j, 0] + ZAp[i, 1] * Ap[j, 1])
            for a in range(r):
                s += Om[i, a] * Zm[a, j]
            Zd[i, j] = s

    # h1 = A_dot qd_k + 2 a xdot_c + a^2 x_c ; h2 = Z_dot qd_k ; nu1 = Z qd_k
    for l_ in range(2):
        s1 = 0.0
        s2 = 0.0
        for c in range(n):
            s1 += Ad[l_, c] * qd[c]
            s2 += A[l_, c] * qd[c]
        h1[l_] = s1 + 2.0 * a_g * s2 + a_g * a_g * (xc0 if l_ == 0 else xc1)
    for i in range(r):
        s1 = 0.0
        s2 = 0.0
        for c in range(n):
            s1 += Zd[i, c] * qd[c]
            s2 += Zm[i, c] * qd[c]
        h2[i] = s1
        nu1[i] = s2

    # path tracking (eqs 14-15)
    for a in range(3):
        for b in range(3):
            s = 0.0
            for c in range(3):
                s += R_e[a, c] * des[phi, 9 + 3 * b + c]  # R_d^T[c, b] = R_d[b, c]
            Rt[a, b] = s  # R~ = R_e R_d^T  (R_w no longer needed)
    orientation_error_into(Rt, eq)
    od0 = Rt[0, 0] * des[phi, 18] + Rt[0, 1] * des[phi, 19] + Rt[0, 2] * des[phi, 20]
    od1 = Rt[1, 0] * des[phi, 18] + Rt[1, 1] * des[phi, 19] + Rt[1, 2] * des[phi, 20]
    od2 = Rt[2, 0] * des[phi, 18] + Rt[2, 1] * des[phi, 19] + Rt[2, 2] * des[phi, 20]
    odd0 = Rt[0, 0] * des[phi, 21] + Rt[0, 1] * des[phi, 22] + Rt[0, 2] * des[phi, 23]
    odd1 = Rt[1, 0] * des[phi, 21] + Rt[1, 1] * des[phi, 22] + Rt[1, 2] * des[phi, 23]
    odd2 = Rt[2, 0] * des[phi, 21] + Rt[2, 1] * des[phi, 22] + Rt[2, 2] * des[phi, 23]
    cx, cy, cz = _cross_into(vec[3], vec[4], vec[5], od0, od1, od2)
    te0 = pe0 - des[phi, 0]
    te1 = pe1 - des[phi, 1]
    te2 = pe2 - des[phi, 2]
    rhs[0] = des[phi, 6] - d1 * (vec[0] - des[phi, 3]) - k1 * te0
    rhs[1] = des[phi, 7] - d1 * (vec[1] - des[phi, 4]) - k1 * te1
    rhs[2] = des[phi, 8] - d1 * (vec[2] - des[phi, 5]) - k1 * te2
    rhs[3] = cx + odd0 - d2 * (vec[3] - od0) - k2 * eq[0]
    rhs[4] = cy + odd1 - d2 * (vec[4] - od1) - k2 * eq[1]
    rhs[5] = cz + odd2 - d2 * (vec[5] - od2) - k2 * eq[2]
    # J_l = J_e blockdiag(Z^T, I) (6, r + m); J_l_dot nu = Jed_k Z^T nu1 + Je_k Zd^T nu1 + Jed_a qd_a
    for a in range(6):
        for b in range(r):
            s = 0.0
            for c in range(n):
                s += Je[a, c] * Zm[b, c]
            Jl[a, b] = s
        for b in range(m):
            Jl[a, r + b] = Je[a, n + b]
    for c in range(n):
        s1 = 0.0
        s2 = 0.0
        for b in range(r):
            s1 += Zm[b, c] * nu1[b]
            s2 += Zd[b, c] * nu1[b]
        u[c] = s1  # u as scratch: Z^T nu1 (n,)
        od[c, 0] = s2  # od column 0 as scratch: Zd^T nu1 (no longer needed)
    for a in range(6):
        s = 0.0
        for c in range(n):
            s += Jed[a, c] * u[c] + Je[a, c] * od[c, 0]
        for b in range(m):
            s += Jed[a, n + b] * qd[n + b]
        rhs[a] -= s
    # u = J_l^T (J_l J_l^T)^{-1} rhs
    nl = r + m
    for a in range(6):
        for b in range(a, 6):
            s = 0.0
            for c in range(nl):
                s += Jl[a, c] * Jl[b, c]
            S6[a, b] = s
            S6[b, a] = s
    chol_solve_inplace(S6, rhs)
    for c in range(nl):
        s = 0.0
        for a in range(6):
            s += Jl[a, c] * rhs[a]
        u[c] = s
    # eq 8: qddot_k = -A^+ h1 + Z^T (u_c - h2); eq 13: qddot_a = u_a
    for c in range(n):
        s = -(Ap[c, 0] * h1[0] + Ap[c, 1] * h1[1])
        for b in range(r):
            s += Zm[b, c] * (u[b] - h2[b])
        out[c] = s
    for b in range(m):
        out[n + b] = u[r + b]

    # errors for the metrics / exclusion rules
    dx = p_c[0] - pts[0, 0]
    dy = p_c[1] - pts[0, 1]
    dz = p_c[2] - pts[0, 2]
    along = x0 * dx + x1 * dy + x2 * dz
    ex = dx - x0 * along
    ey = dy - x1 * along
    ez = dz - x2 * along
    rcm = math.sqrt(ex * ex + ey * ey + ez * ez)
    tip = math.sqrt(te0 * te0 + te1 * te1 + te2 * te2)
    orient = math.sqrt(eq[0] * eq[0] + eq[1] * eq[1] + eq[2] * eq[2])
    # the shaft axis for the repulsion (R_w's scratch was reused for R~)
    tmp[tmp.shape[0] - 3] = x0
    tmp[tmp.shape[0] - 2] = x1
    tmp[tmp.shape[0] - 1] = x2
    return rcm, tip, orient


def make_workspace(n: int, m: int) -> tuple[np.ndarray, ...]:
    """Work arrays of :func:`eval_step` for an arm of ``n`` joints and a tool of ``m`` joints."""
    nj = n + m
    r = n - 2
    f = np.zeros
    return (
        f((nj, 3)), f((nj, 3)), f((nj, 3, 3)), f((m + 2, 3)), f((3, 3)),  # o z Rb pts R_e
        f((6, nj)), f((6, nj)),  # Je Jed
        f((2, n)), f((2, n)), f((2, 2)), f((n, 2)), f((r, 2)),  # A Ad G Ap ZAp
        f((r, n)), f((r, r)), np.eye(r), f((r, r)),  # M K Wv Bk
        f((r, n)), f((r, n)), f((r, max(r, n))), f((r, r)),  # Zm Zd X Om
        f((6, r + m)), f((6, 6)), f(6), f(max(nj, r + m)),  # Jl S6 rhs u
        f((nj, 3)), f((nj, 3)), f((nj, 3)), f(6), f((3, 3)), f(3),  # od w zd vec Rt eq
        f(2), f(r), f(r), f(3 * r + 3 + 16),  # h1 h2 nu1 tmp
    )


def make_rollout_workspace(n: int, m: int) -> tuple[np.ndarray, ...]:
    """The per-candidate state and scratch of :func:`rollout` beyond :func:`make_workspace`: ``q, qd, qdd``
    (nj,), the cull state ``ref`` (m + 1, 2, 3) and ``cnt`` (m + 1,) int, the traversal / sort ``stack``
    (256,) int, ``rinfo`` (5,), ``fout`` (4 + m,), the isotropy state ``JJ, V6, B6, T6`` (6, 6), ``ext``
    (3, 6), ``piv`` (6,) int, ``xw`` (3,) and the fallback's ``lb`` (m + 1,), ``last`` (m + 1, 2, 3).
    Made once per thread and reused (:func:`reset_workspace` restores it before each rollout)."""
    nj = n + m
    f = np.zeros
    return (
        f(nj), f(nj), f(nj), np.full((m + 1, 2, 3), np.nan), f(m + 1, np.int64), f(256, np.int64),  # q .. stack
        f(5), f(4 + m), f((6, 6)), np.eye(6), f((6, 6)), f((6, 6)),  # rinfo fout JJ V6 B6 T6
        np.full((3, 6), np.nan), f(6, np.int64), f(3), f(m + 1), f((m + 1, 2, 3)),  # ext piv xw lb last
    )


def reset_workspace(work: tuple[np.ndarray, ...], fresh: tuple[np.ndarray, ...]) -> None:
    """Copy the arrays of ``fresh`` (as :func:`make_workspace` / :func:`make_rollout_workspace` made them)
    over the reused ``work``, so that a rollout on ``work`` gives the result of one on new arrays, bit for bit
    (the warm-started bases start at the identity, the cull and eigenvector markers at NaN)."""
    for a, b in zip(work, fresh, strict=True):
        np.copyto(a, b)


# Acceptance bounds of the refined extreme eigenvalues of J_e J_e^T (relative): the residual bound gives an
# eigenvalue within 1e-11 of each, the definiteness checks that none lies 1e-10 beyond them, so kappa is within
# ~1e-10 of the exact one (the bench's equivalence bound on k_kappa is 1e-9). Beyond kappa ~ 100 the rounding of
# J_e J_e^T itself exceeds the residual bound and every step takes the full decomposition (same result, slower).
_ISO_RESIDUAL = 1e-11
_ISO_MARGIN = 1e-10


@njit(**_KERNEL)
def _rayleigh(K, V, iv, iy):
    """Rayleigh quotient ``rho = v^T K v`` of the unit ``v = V[iv]`` (6,) and the residual norm
    ``|K v - rho v|`` for ``K`` (6, 6) (row ``V[iy]`` scratch; rows by index, so that no view is taken)."""
    k = _TASK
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


@njit(**_KERNEL)
def _inverse_iteration(K, V, iv, iy, S, piv):
    """Refine the unit ``v = V[iv]`` (6,) towards the eigenvector of the symmetric ``K`` (6, 6) nearest its
    Rayleigh quotient ``rho0``: two solves with ``K - rho0 I`` (one LU with partial pivoting in ``S`` (6, 6), row swaps
    in ``piv``). From the previous step's eigenvector (angle ``theta``) each solve multiplies the angle by
    ``~theta^2`` (``|lambda - rho0| / gap``), so from ``theta ~ 1e-4`` the result is the eigenvector to
    rounding (one solve leaves a residual ~``theta^3 gap``, above the caller's bound: measured, it never
    passes). Returns ``(rho, residual)`` of the refined
    ``v`` (:func:`_rayleigh`, row ``V[iy]`` its scratch)."""
    k = _TASK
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
            S[c, c] = _EPS * scale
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


@njit(**_KERNEL)
def _shift_is_definite(K, shift, sign, S):
    """True when ``sign (K - shift I)`` (6, 6) is positive definite (its Cholesky factorisation in ``S``
    succeeds)."""
    k = _TASK
    for a in range(k):
        for b in range(k):
            S[a, b] = sign * K[a, b]
        S[a, a] -= sign * shift
    return cholesky_lower_inplace(S)


@njit(**_KERNEL)
def _kappa(lmin, lmax, cols):
    """``sigma_max / sigma_min`` from the extreme eigenvalues of ``J J^T``; ``inf`` below numpy's rank
    tolerance (``sigma_min <= sigma_max max(rows, cols) eps``), as ``metrics.isotropy``."""
    smax = math.sqrt(max(lmax, 0.0))
    smin = math.sqrt(max(lmin, 0.0))
    if smin <= smax * max(6, cols) * _EPS:
        return np.inf
    return smax / smin


@njit(**_KERNEL)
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
    sym_eig_warm(JJ, V6, B6, T6)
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


# ------------------------------------------------------------------------------------- cloud hierarchy
@njit(**_KERNEL)
def build_bvh(points, leaf_size):
    """Median-split bounding-box hierarchy over ``points`` (M, 3).

    Returns
    -------
    order : (M,) permutation; the points of node ``i`` are ``points[order[start[i]:end[i]]]``.
    lo, hi : (nodes, 3) axis-aligned boxes.  start, end, left, right : (nodes,) ranges and children
        (``left = -1`` for a leaf). Node 0 is the root.
    """
    m_pts = points.shape[0]
    cap = max(1, 2 * (m_pts // max(1, leaf_size)) + 3)
    lo = np.empty((cap, 3))
    hi = np.empty((cap, 3))
    start = np.empty(cap, np.int64)
    end = np.empty(cap, np.int64)
    left = np.full(cap, -1, np.int64)
    right = np.full(cap, -1, np.int64)
    order = np.arange(m_pts)
    count = 1
    start[0] = 0
    end[0] = m_pts
    stack = np.empty(128, np.int64)
    sp = 0
    stack[sp] = 0
    sp += 1
    while sp > 0:
        sp -= 1
        node = stack[sp]
        s0, e0 = start[node], end[node]
        for a in range(3):
            lo[node, a] = np.inf
            hi[node, a] = -np.inf
        for i in range(s0, e0):
            for a in range(3):
                v = points[order[i], a]
                if v < lo[node, a]:
                    lo[node, a] = v
                if v > hi[node, a]:
                    hi[node, a] = v
        if e0 - s0 <= leaf_size or count + 2 > cap:
            continue
        axis = 0
        ext = hi[node, 0] - lo[node, 0]
        for a in range(1, 3):
            if hi[node, a] - lo[node, a] > ext:
                ext = hi[node, a] - lo[node, a]
                axis = a
        seg = order[s0:e0].copy()
        keys = np.empty(e0 - s0)
        for i in range(e0 - s0):
            keys[i] = points[seg[i], axis]
        srt = np.argsort(keys, kind="mergesort")
        for i in range(e0 - s0):
            order[s0 + i] = seg[srt[i]]
        mid = (s0 + e0) // 2
        lc = count
        rc = count + 1
        count += 2
        left[node] = lc
        right[node] = rc
        start[lc] = s0
        end[lc] = mid
        start[rc] = mid
        end[rc] = e0
        stack[sp] = lc
        sp += 1
        stack[sp] = rc
        sp += 1
    return order, lo[:count].copy(), hi[:count].copy(), start[:count].copy(), end[:count].copy(), \
        left[:count].copy(), right[:count].copy()


@njit(**_KERNEL, inline="always")
def _seg_box_lower_bound(a0, a1, a2, b0, b1, b2, lo, hi, node):
    """A lower bound of the distance from the segment [a, b] to the box of ``node``: the larger of the gap
    between the two boxes and (distance from the box centre to the segment) - (half diagonal)."""
    g2 = 0.0
    for ax in range(3):
        sa = a0 if ax == 0 else (a1 if ax == 1 else a2)
        sb = b0 if ax == 0 else (b1 if ax == 1 else b2)
        smin = min(sa, sb)
        smax = max(sa, sb)
        gap = max(lo[node, ax] - smax, smin - hi[node, ax], 0.0)
        g2 += gap * gap
    gap_bound = math.sqrt(g2)
    c0 = 0.5 * (lo[node, 0] + hi[node, 0])
    c1 = 0.5 * (lo[node, 1] + hi[node, 1])
    c2 = 0.5 * (lo[node, 2] + hi[node, 2])
    h0 = 0.5 * (hi[node, 0] - lo[node, 0])
    h1 = 0.5 * (hi[node, 1] - lo[node, 1])
    h2 = 0.5 * (hi[node, 2] - lo[node, 2])
    ab0, ab1, ab2 = b0 - a0, b1 - a1, b2 - a2
    l2 = ab0 * ab0 + ab1 * ab1 + ab2 * ab2
    t = 0.0
    if l2 > 0.0:
        t = ((c0 - a0) * ab0 + (c1 - a1) * ab1 + (c2 - a2) * ab2) / l2
        t = min(max(t, 0.0), 1.0)
    d0 = c0 - (a0 + t * ab0)
    d1 = c1 - (a1 + t * ab1)
    d2 = c2 - (a2 + t * ab2)
    sphere_bound = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) - math.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
    return max(gap_bound, sphere_bound)


@njit(**_KERNEL, inline="always")
def _point_seg_dist(px, py, pz, a0, a1, a2, ab0, ab1, ab2, inv_ab2):
    """Distance from p to the segment a + t ab, exactly as proximity.generalized_repulsive_force."""
    t = ((px - a0) * ab0 + (py - a1) * ab1 + (pz - a2) * ab2) * inv_ab2
    t = min(max(t, 0.0), 1.0)
    rx = a0 + t * ab0 - px
    ry = a1 + t * ab1 - py
    rz = a2 + t * ab2 - pz
    return math.sqrt(rx * rx + ry * ry + rz * rz)


@njit(**_KERNEL)
def bvh_range(cloud, lo, hi, start, end, left, right, seg_pts, link, radius, out_pts, out_d, stack):
    """Cloud points within ``radius`` of the segment [a, b] = ``seg_pts[link], seg_pts[link + 1]``, with their
    distances, sorted by distance.

    ``cloud`` is the (M, 3) cloud in hierarchy order. Writes ``out_pts[link, :, :k]`` (links, 3, cap),
    ``out_d[link, :k]`` (links, cap); returns k.
    """
    a0, a1, a2 = seg_pts[link, 0], seg_pts[link, 1], seg_pts[link, 2]
    b0, b1, b2 = seg_pts[link + 1, 0], seg_pts[link + 1, 1], seg_pts[link + 1, 2]
    ab0, ab1, ab2 = b0 - a0, b1 - a1, b2 - a2
    l2 = ab0 * ab0 + ab1 * ab1 + ab2 * ab2
    inv = 1.0 / l2 if l2 > 0.0 else 0.0
    k = 0
    sp = 0
    stack[sp] = 0
    sp += 1
    while sp > 0:
        sp -= 1
        node = stack[sp]
        if _seg_box_lower_bound(a0, a1, a2, b0, b1, b2, lo, hi, node) > radius:
            continue
        if left[node] >= 0:
            stack[sp] = left[node]
            stack[sp + 1] = right[node]
            sp += 2
            continue
        for i in range(start[node], end[node]):
            d = _point_seg_dist(cloud[i, 0], cloud[i, 1], cloud[i, 2], a0, a1, a2, ab0, ab1, ab2, inv)
            if d <= radius:
                out_pts[link, 0, k] = cloud[i, 0]
                out_pts[link, 1, k] = cloud[i, 1]
                out_pts[link, 2, k] = cloud[i, 2]
                out_d[link, k] = d
                k += 1
    _sort_by_distance(out_d, out_pts, link, k, stack)
    return k


_SMALL_SORT = 15  # numba's quicksort: partitions below this size are insertion-sorted


@njit(**_KERNEL, inline="always")
def _swap_entries(d, p, link, i, j):
    t = d[link, i]
    d[link, i] = d[link, j]
    d[link, j] = t
    for c in range(3):
        t = p[link, c, i]
        p[link, c, i] = p[link, c, j]
        p[link, c, j] = t


@njit(**_KERNEL)
def _sort_by_distance(d, p, link, k, stack):
    """Sort ``d[link, :k]`` ascending in place, permuting the columns ``p[link, :, :k]`` alike, without
    allocating. The comparisons and swaps are those of numba's ``np.argsort`` (quicksort: median of three,
    insertion sort below 15 entries), so ties keep the order ``np.argsort`` gave them and the summation order
    of the forces is unchanged. ``stack`` (>= 200,) int scratch holds the pending partitions."""
    if k < 2:
        return
    n = 1
    stack[0] = 0
    stack[1] = k - 1
    while n > 0:
        n -= 1
        low = stack[2 * n]
        high = stack[2 * n + 1]
        while high - low >= _SMALL_SORT:
            mid = (low + high) >> 1
            if d[link, mid] < d[link, low]:
                _swap_entries(d, p, link, low, mid)
            if d[link, high] < d[link, mid]:
                _swap_entries(d, p, link, high, mid)
            if d[link, mid] < d[link, low]:
                _swap_entries(d, p, link, low, mid)
            pivot = d[link, mid]
            _swap_entries(d, p, link, high, mid)
            i = low
            j = high - 1
            while True:
                while i < high and d[link, i] < pivot:
                    i += 1
                while j >= low and pivot < d[link, j]:
                    j -= 1
                if i >= j:
                    break
                _swap_entries(d, p, link, i, j)
                i += 1
                j -= 1
            _swap_entries(d, p, link, i, high)
            if high - i > i - low:  # push the larger part, go on with the smaller
                if high > i:
                    stack[2 * n] = i + 1
                    stack[2 * n + 1] = high
                    n += 1
                high = i - 1
            else:
                if i > low:
                    stack[2 * n] = low
                    stack[2 * n + 1] = i - 1
                    n += 1
                low = i + 1
        for i in range(low + 1, high + 1):  # insertion sort of d[link, low:high + 1]
            v = d[link, i]
            p0, p1, p2 = p[link, 0, i], p[link, 1, i], p[link, 2, i]
            j = i
            while j > low and v < d[link, j - 1]:
                d[link, j] = d[link, j - 1]
                p[link, 0, j] = p[link, 0, j - 1]
                p[link, 1, j] = p[link, 1, j - 1]
                p[link, 2, j] = p[link, 2, j - 1]
                j -= 1
            d[link, j] = v
            p[link, 0, j] = p0
            p[link, 1, j] = p1
            p[link, 2, j] = p2


@njit(**_KERNEL)
def bvh_nearest(cloud, lo, hi, start, end, left, right, a, b, bound, stack):
    """Distance from the segment [a, b] to the nearest cloud point if it is below ``bound``, else ``bound``."""
    a0, a1, a2 = a[0], a[1], a[2]
    b0, b1, b2 = b[0], b[1], b[2]
    ab0, ab1, ab2 = b0 - a0, b1 - a1, b2 - a2
    l2 = ab0 * ab0 + ab1 * ab1 + ab2 * ab2
    inv = 1.0 / l2 if l2 > 0.0 else 0.0
    best = bound
    sp = 0
    stack[sp] = 0
    sp += 1
    while sp > 0:
        sp -= 1
        node = stack[sp]
        if _seg_box_lower_bound(a0, a1, a2, b0, b1, b2, lo, hi, node) >= best:
            continue
        lc = left[node]
        if lc >= 0:
            rc = right[node]
            # visit the nearer child first (pushed last)
            dl = _seg_box_lower_bound(a0, a1, a2, b0, b1, b2, lo, hi, lc)
            dr = _seg_box_lower_bound(a0, a1, a2, b0, b1, b2, lo, hi, rc)
            if dl < dr:
                stack[sp] = rc
                stack[sp + 1] = lc
            else:
                stack[sp] = lc
                stack[sp + 1] = rc
            sp += 2
            continue
        for i in range(start[node], end[node]):
            d = _point_seg_dist(cloud[i, 0], cloud[i, 1], cloud[i, 2], a0, a1, a2, ab0, ab1, ab2, inv)
            if d < best:
                best = d
    return best


# ---------------------------------------------------------------------------------- repulsion (18-21)
@njit(**_KERNEL)
def repulse(seg_pts, x_w, z, o, n, p_c, d_c, d_0, k_rep, cloud, lo, hi, start, end, left, right, margin,
            ref, cnt, buf_p, buf_d, stack, fout, info):
    """Eqs 18-21 at one step with exact culling; same result as ``generalized_repulsive_force``.

    Per link ``k`` a set ``S_k`` of cloud points within ``R = d_c + d_0 + 2 margin`` of the link (at the pose
    of its last refresh, endpoints ``ref[k]``) is kept, sorted by that distance ``d_ref``. A link is refreshed
    when one of its end points has moved more than ``margin``. With ``delta`` the largest end-point
    displacement since the refresh, every point's current distance is within ``delta`` of ``d_ref``, so:

    * the points with ``d_ref > reach + delta`` cannot be in reach (no force), and those outside ``S_k`` are
      farther than ``R - margin > reach``;
    * the scan of the sorted ``S_k`` stops at ``d_ref - delta > max(reach, best)``; the minimum found is the
      exact minimum over the whole cloud when it is ``<= R - margin`` ("resolved").

    Parameters
    ----------
    seg_pts : (m + 2, 3) [p_w, p_s, p_1 .. p_m]; link k is [seg_pts[k], seg_pts[k + 1]].
    x_w : (3,) shaft axis.  z, o : (nj, 3) joint axes / origins (for the link Jacobians J_k).
    ref : (m + 1, 2, 3) end points at each link's refresh (NaN = never refreshed).  cnt : (m + 1,) |S_k|.
    buf_p : (m + 1, 3, cap), buf_d : (m + 1, cap) the sets.  fout : (4 + m,) output F_r.
    info : (5,) out: [min distance, its link, resolved (1/0), link refreshes done, points visited].

    Returns
    -------
    0 (ok), 1 (penetrated: min distance <= d_c; fout undefined).
    """
    n_links = seg_pts.shape[0] - 1
    reach = d_c + d_0
    radius = reach + 2.0 * margin
    scale0 = k_rep / (d_0 * d_0)
    for i in range(fout.shape[0]):
        fout[i] = 0.0
    best = np.inf
    best_link = -1
    refreshes = 0
    visits = 0
    # per-link force sums: F_k (3) and S_k = sum (p* - p_c) x f (3)
    for k in range(n_links):
        a0, a1, a2 = seg_pts[k, 0], seg_pts[k, 1], seg_pts[k, 2]
        b0, b1, b2 = seg_pts[k + 1, 0], seg_pts[k + 1, 1], seg_pts[k + 1, 2]
        da = math.sqrt((a0 - ref[k, 0, 0]) ** 2 + (a1 - ref[k, 0, 1]) ** 2 + (a2 - ref[k, 0, 2]) ** 2)
        db = math.sqrt((b0 - ref[k, 1, 0]) ** 2 + (b1 - ref[k, 1, 1]) ** 2 + (b2 - ref[k, 1, 2]) ** 2)
        delta = max(da, db)
        if not delta <= margin:  # also true for NaN (never refreshed)
            cnt[k] = bvh_range(cloud, lo, hi, start, end, left, right, seg_pts, k, radius, buf_p, buf_d, stack)
            for c in range(3):
                ref[k, 0, c] = seg_pts[k, c]
                ref[k, 1, c] = seg_pts[k + 1, c]
            delta = 0.0
            refreshes += 1
        ab0, ab1, ab2 = b0 - a0, b1 - a1, b2 - a2
        l2 = ab0 * ab0 + ab1 * ab1 + ab2 * ab2
        inv = 1.0 / l2 if l2 > 0.0 else 0.0
        fx = 0.0
        fy = 0.0
        fz = 0.0
        sx = 0.0
        sy = 0.0
        sz = 0.0
        for i in range(cnt[k]):
            if buf_d[k, i] - delta > max(reach, best):
                break
            visits += 1
            px, py, pz = buf_p[k, 0, i], buf_p[k, 1, i], buf_p[k, 2, i]
            t = ((px - a0) * ab0 + (py - a1) * ab1 + (pz - a2) * ab2) * inv
            t = min(max(t, 0.0), 1.0)
            qx = a0 + t * ab0
            qy = a1 + t * ab1
            qz = a2 + t * ab2
            rx = qx - px
            ry = qy - py
            rz = qz - pz
            d = math.sqrt(rx * rx + ry * ry + rz * rz)
            if d < best:
                best = d
                best_link = k
            if d < reach:
                gap = reach - d
                psi = gap * (1.0 / d_0)
                psi *= psi
                s = math.log1p(-psi) * gap / ((psi - 1.0) * d) * scale0
                ffx = s * rx
                ffy = s * ry
                ffz = s * rz
                fx += ffx
                fy += ffy
                fz += ffz
                cx, cy, cz = _cross_into(qx - p_c[0], qy - p_c[1], qz - p_c[2], ffx, ffy, ffz)
                sx += cx
                sy += cy
                sz += cz
        fout[0] += x_w[0] * fx + x_w[1] * fy + x_w[2] * fz
        fout[1] += sx
        fout[2] += sy
        fout[3] += sz
        if k >= 1 and (fx != 0.0 or fy != 0.0 or fz != 0.0):
            # moment about p_k (end of link k): S_k + (p_c - p_k) x F_k; then J_k^T [F_k; M_k]
            cx, cy, cz = _cross_into(p_c[0] - b0, p_c[1] - b1, p_c[2] - b2, fx, fy, fz)
            mx, my, mz = sx + cx, sy + cy, sz + cz
            for j in range(k):  # tool joint j (0-based) moves link k's end
                jj = n + j
                vx, vy, vz = _cross_into(z[jj, 0], z[jj, 1], z[jj, 2], b0 - o[jj, 0], b1 - o[jj, 1],
                                         b2 - o[jj, 2])
                fout[4 + j] += vx * fx + vy * fy + vz * fz + z[jj, 0] * mx + z[jj, 1] * my + z[jj, 2] * mz
    info[0] = best
    info[1] = best_link
    info[2] = 1.0 if best <= radius - margin else 0.0
    info[3] = refreshes
    info[4] = visits
    if best <= d_c:
        return 1
    return 0


@njit(**_KERNEL)
def pressure_sum(seg_pts, center, rho):
    """``f_delta = sum_k max(rho - alpha_k, 0)`` of eq 27 (alpha_k: segment k to the sphere centre)."""
    if rho <= 0.0:
        return 0.0
    total = 0.0
    for k in range(seg_pts.shape[0] - 1):
        a0, a1, a2 = seg_pts[k, 0], seg_pts[k, 1], seg_pts[k, 2]
        ab0 = seg_pts[k + 1, 0] - a0
        ab1 = seg_pts[k + 1, 1] - a1
        ab2 = seg_pts[k + 1, 2] - a2
        l2 = ab0 * ab0 + ab1 * ab1 + ab2 * ab2
        num = (center[0] - a0) * ab0 + (center[1] - a1) * ab1 + (center[2] - a2) * ab2
        t = num / l2 if l2 > 0.0 else 0.0
        t = min(max(t, 0.0), 1.0)
        d0 = center[0] - (a0 + t * ab0)
        d1 = center[1] - (a1 + t * ab1)
        d2 = center[2] - (a2 + t * ab2)
        alpha = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        total += max(rho - alpha, 0.0)
    return total


@njit(**_KERNEL)
def exact_min_distance(seg_hist, steps, cloud, lo, hi, start, end, left, right, slack, stack, lb, last):
    """Minimum over steps ``0..steps-1`` and links of the exact link-to-cloud distance, by bounded nearest
    queries; a link is skipped while (a lower bound at its last query) - (end-point displacement since) can
    not beat the minimum so far. ``seg_hist`` : (N, m + 2, 3) end points per step; ``lb`` (m + 1,) and
    ``last`` (m + 1, 2, 3) are scratch (the caller's, so that nothing is allocated)."""
    n_links = seg_hist.shape[1] - 1
    best = np.inf
    for k in range(n_links):
        lb[k] = -np.inf
    for s in range(steps):
        for k in range(n_links):
            if lb[k] > -np.inf:
                da = 0.0
                db = 0.0
                for c in range(3):
                    da += (seg_hist[s, k, c] - last[k, 0, c]) ** 2
                    db += (seg_hist[s, k + 1, c] - last[k, 1, c]) ** 2
                if lb[k] - math.sqrt(max(da, db)) >= best:
                    continue
            bound = best + slack
            d = bvh_nearest(cloud, lo, hi, start, end, left, right, seg_hist[s, k], seg_hist[s, k + 1], bound,
                            stack)
            lb[k] = d  # exact if < bound, else a lower bound
            for c in range(3):
                last[k, 0, c] = seg_hist[s, k, c]
                last[k, 1, c] = seg_hist[s, k + 1, c]
            if d < best:
                best = d
    return best


# ----------------------------------------------------------------------------------------- the rollout
@njit(**_KERNEL, nogil=True)
def rollout(q0, p_c, Z0, gains, des, dt, transient_steps, record_every, tip_bound, rcm_bound,
            jR, jt, jax, jtype, n, frame_R, frame_t, W, RW,
            d_c, d_0, k_rep, cloud, lo, hi, start, end, left, right, margin, buf_p, buf_d,
            center, rho, forces, k_delta, k_kappa, rec_q, seg_hist, info):
    """The per-step loop of ``rollout.simulate_candidate`` for one candidate (same order and rules).

    At step ``phi`` (``t = phi dt``): model at (q, qdot) -> record -> errors and summaries -> non-finite /
    tracking exclusion -> repulsion and penetration -> sets -> semi-implicit Euler. ``des`` (N, 24) holds the
    desired state of every step. Results go to ``forces`` (N, 4 + m), ``k_delta``, ``k_kappa`` (N,),
    ``rec_q`` (records, nj) and ``info`` (see ``I_*``). Runs without the GIL (threads may run candidates
    in parallel; every array argument is the caller's own except the shared read-only ones).
    ``W`` and ``RW`` are the work arrays of :func:`make_workspace` and :func:`make_rollout_workspace` as
    :func:`reset_workspace` leaves them: nothing is allocated here.
    """
    steps = des.shape[0]
    nj = q0.shape[0]
    m = nj - n
    q, qd, qdd, ref, cnt, stack, rinfo, fout, JJ, V6, B6, T6, ext, piv, xw, lb, last = RW
    for i in range(nj):
        q[i] = q0[i]
    n_links = m + 1
    have_cloud = cloud.shape[0] > 0
    max_rcm = 0.0
    max_tip = 0.0
    max_orient = 0.0
    min_dist = np.inf
    min_link = -1
    resolved = False
    status = ST_FEASIBLE
    done = steps
    rep_steps = 0  # steps whose repulsion was evaluated (they enter min_forbidden_distance)
    refreshes = 0
    visits = 0
    # the work arrays read in the loop, taken out of W once (each tuple item taken is a reference count)
    o_j, z_j, seg_pts, Je, tmp = W[0], W[1], W[3], W[5], W[33]
    n_rec = 0
    for phi in range(steps):
        rcm, tip, orient = eval_step(q, qd, des, phi, p_c, Z0, gains, jR, jt, jax, jtype, n, frame_R, frame_t,
                                     W, qdd)
        if phi % record_every == 0:
            for i in range(nj):
                rec_q[n_rec, i] = q[i]
            n_rec += 1
        if rcm > max_rcm:
            max_rcm = rcm
        if orient > max_orient:
            max_orient = orient
        if phi >= transient_steps and tip > max_tip:
            max_tip = tip
        finite = math.isfinite(rcm) and math.isfinite(tip)
        for i in range(nj):
            if not math.isfinite(qdd[i]):
                finite = False
        if not finite:
            status = ST_NONFINITE
            done = phi
            break
        if tip > tip_bound or rcm > rcm_bound:
            status = ST_TRACKING
            done = phi
            info[I_BREAK_TIP] = tip
            info[I_BREAK_RCM] = rcm
            break
        xw[0] = tmp[tmp.shape[0] - 3]
        xw[1] = tmp[tmp.shape[0] - 2]
        xw[2] = tmp[tmp.shape[0] - 1]
        for i in range(n_links + 1):
            for c in range(3):
                seg_hist[phi, i, c] = seg_pts[i, c]
        rep_steps = phi + 1
        if have_cloud:
            pen = repulse(seg_pts, xw, z_j, o_j, n, p_c, d_c, d_0, k_rep, cloud, lo, hi, start, end, left,
                          right, margin, ref, cnt, buf_p, buf_d, stack, fout, rinfo)
            refreshes += int(rinfo[3])
            visits += int(rinfo[4])
            if rinfo[2] > 0.0:
                resolved = True
                if rinfo[0] < min_dist:
                    min_dist = rinfo[0]
            if pen == 1:
                status = ST_PENETRATION
                done = phi
                min_link = int(rinfo[1])
                info[I_BREAK_TIP] = rinfo[0]
                break
            for i in range(4 + m):
                forces[phi, i] = fout[i]
        k_delta[phi] = pressure_sum(seg_pts, center, rho)
        k_kappa[phi] = isotropy_warm(Je, JJ, V6, B6, T6, ext, piv)[0]
        if not math.isfinite(k_kappa[phi]):  # J_e singular: excluded, as in the reference
            status = ST_SINGULAR
            done = phi
            break
        # semi-implicit Euler: velocity first, then position with the new velocity
        for i in range(nj):
            qd[i] = qd[i] + qdd[i] * dt
            q[i] = q[i] + qd[i] * dt
    fallback = 0
    if have_cloud and rep_steps > 0 and not resolved:
        # the links never came within R - margin of the cloud: the minimum needs exact nearest queries
        min_dist = exact_min_distance(seg_hist, rep_steps, cloud, lo, hi, start, end, left, right, 1e-3, stack,
                                      lb, last)
        fallback = 1
    info[I_STATUS] = status
    info[I_DONE] = done
    info[I_MAX_RCM] = max_rcm
    info[I_MAX_TIP] = max_tip
    info[I_MAX_ORIENT] = max_orient
    info[I_MIN_DIST] = min_dist
    info[I_MIN_LINK] = min_link
    info[I_REFRESHES] = refreshes
    info[I_FALLBACK] = fallback
    info[I_VISITS] = visits
    return n_rec


@njit(**_KERNEL)
def repulse_sequence(seg_seq, xw_seq, z_seq, o_seq, n, p_c, d_c, d_0, k_rep, cloud, lo, hi, start, end, left,
                     right, margin, forces, out):
    """:func:`repulse` over a sequence of tool poses with one cull state (as the rollout uses it).

    seg_seq : (T, m + 2, 3) link end points; xw_seq : (T, 3); z_seq, o_seq : (T, nj, 3).
    forces : (T, 4 + m) out.  out : (T, 4) out: [min distance, its link, resolved, penetrated].
    Returns the number of link refreshes.
    """
    steps = seg_seq.shape[0]
    n_links = seg_seq.shape[1] - 1
    cap = max(1, cloud.shape[0])
    buf_p = np.zeros((n_links, 3, cap))
    buf_d = np.zeros((n_links, cap))
    ref = np.full((n_links, 2, 3), np.nan)
    cnt = np.zeros(n_links, np.int64)
    stack = np.empty(256, np.int64)
    rinfo = np.zeros(5)
    fout = np.zeros(forces.shape[1])
    refreshes = 0
    for s in range(steps):
        pen = repulse(seg_seq[s], xw_seq[s], z_seq[s], o_seq[s], n, p_c, d_c, d_0, k_rep, cloud, lo, hi, start,
                      end, left, right, margin, ref, cnt, buf_p, buf_d, stack, fout, rinfo)
        refreshes += int(rinfo[3])
        for i in range(forces.shape[1]):
            forces[s, i] = fout[i] if pen == 0 else np.nan
        out[s, 0] = rinfo[0]
        out[s, 1] = rinfo[1]
        out[s, 2] = rinfo[2]
        out[s, 3] = pen
    return refreshes
