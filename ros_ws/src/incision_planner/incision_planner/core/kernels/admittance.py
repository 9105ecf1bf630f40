"""One evaluation of the admittance model (eqs 7-15) with analytic time derivatives: :func:`eval_step`.

Part of the fast engine's kernels (:mod:`.kernels`); arrays are float64 in the robot base frame.
"""

from __future__ import annotations

import math

from numba import njit

from .algebra import chol_solve_inplace, cross_into, orientation_error_into, sym_eig_warm
from .kinematics import kinematics
from .options import KERNEL


# ------------------------------------------------------------------------------------- admittance (7-15)
@njit(**KERNEL)
def eval_step(q, qd, des, phi, p_c, Z0, gains, jR, jt, jax, jtype, n, m, frame_R, frame_t, W, out):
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
    nj = n + m
    r = n - 2
    kinematics(q, jR, jt, jax, jtype, n, m, frame_R, frame_t, o, z, Rb, pts, R_e)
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
            cx, cy, cz = cross_into(wx, wy, wz, dx, dy, dz)
            od[j, 0] = od[j - 1, 0] + cx
            od[j, 1] = od[j - 1, 1] + cy
            od[j, 2] = od[j - 1, 2] + cz
            cx, cy, cz = cross_into(wx, wy, wz, z[j, 0], z[j, 1], z[j, 2])
            zd[j, 0] = cx
            zd[j, 1] = cy
            zd[j, 2] = cz
            for a in range(3):
                w[j, a] = w[j - 1, a] + z[j, a] * qd[j]
    # tip Jacobian J_e (6, nj) and V_e (in vec)
    for a in range(6):
        vec[a] = 0.0
    for i in range(nj):
        cx, cy, cz = cross_into(z[i, 0], z[i, 1], z[i, 2], pe0 - o[i, 0], pe1 - o[i, 1], pe2 - o[i, 2])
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
        ax, ay, az = cross_into(zd[i, 0], zd[i, 1], zd[i, 2], pe0 - o[i, 0], pe1 - o[i, 1], pe2 - o[i, 2])
        bx, by, bz = cross_into(z[i, 0], z[i, 1], z[i, 2], ped0 - od[i, 0], ped1 - od[i, 1], ped2 - od[i, 2])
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
    yd0, yd1, yd2 = cross_into(ww0, ww1, ww2, y0, y1, y2)
    zd0, zd1, zd2 = cross_into(ww0, ww1, ww2, z0, z1, z2)
    for i in range(n):
        ex, ey, ez = p_c[0] - o[i, 0], p_c[1] - o[i, 1], p_c[2] - o[i, 2]
        cx, cy, cz = cross_into(z[i, 0], z[i, 1], z[i, 2], ex, ey, ez)
        A[0, i] = y0 * cx + y1 * cy + y2 * cz
        A[1, i] = z0 * cx + z1 * cy + z2 * cz
        # d/dt (z_i x (p_c - o_i)) = zd_i x (p_c - o_i) - z_i x od_i
        ax, ay, az = cross_into(zd[i, 0], zd[i, 1], zd[i, 2], ex, ey, ez)
        bx, by, bz = cross_into(z[i, 0], z[i, 1], z[i, 2], od[i, 0], od[i, 1], od[i, 2])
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
    sym_eig_warm(K, Wv, Bk, X, r)  # X is free until below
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
    cx, cy, cz = cross_into(vec[3], vec[4], vec[5], od0, od1, od2)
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
