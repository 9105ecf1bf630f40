"""The admittance model (eqs 7-15) for ``LANES`` independent states at once: :func:`eval_step_lanes`.

Structure of arrays: every per-state array has a trailing lane axis of length ``LANES``, and the loops over it
are innermost, so that one instruction can serve all lanes; the chain arrays are shared. Each lane computes
what :func:`.admittance.eval_step` (the reference path) computes for its state. Part of the fast engine's
kernels (:mod:`.kernels`); base frame, float64.
"""

from __future__ import annotations

import math

from numba import njit

from .algebra import cross_into
from .lane_algebra import chol_solve_lanes, kinematics_lanes, orientation_error_lanes, sym_eig_warm_lanes
from .options import KERNEL, LANES

__all__ = ["LANES", "eval_step_lanes"]

# rows of the per-lane scalars ``sc`` (20, L) of the lane workspace
_YD, _ZD, _XC, _OD, _ODD, _TE = 0, 3, 6, 8, 11, 14


@njit(**KERNEL)
def eval_step_lanes(q, qd, des, p_c, Z0, gains, jR, jt, jax, jtype, n, frame_R, frame_t, W, out, err, axis):
    """:func:`.admittance.eval_step` for ``LANES`` states: lane ``ln`` is candidate (or draw) ``ln``.

    Parameters (``L = LANES``, nj = n + m, r = n - 2)
    ----------
    q, qd : (nj, L) joint positions [rad] and rates [rad/s].  des : (24, L) each lane's desired row (the layout
    of ``fast.desired_table``).  p_c : (3, L) incision points [m].  Z0 : (r, n, L) null-space bases at q0.
    gains : (5,) ``a, k1, k2, d1, d2`` (shared).  The chain (jR .. frame_t) as :func:`.kinematics.kinematics`.
    W : the work arrays of :func:`.workspace.make_lane_workspace`; its eigenbases (``W[14]``, (r, r, L)) are
    each lane's warm start, carried from one call to the next.

    Outputs: ``out`` (nj, L) qddot; ``err`` (3, L) the RCM error [m], the tip error norm [m] and the orientation
    error norm [rad]; ``axis`` (3, L) the shaft axis ``x_w`` (base frame).
    """
    (o, z, Rb, pts, R_e, Je, Jed, A, Ad, G, Ap, ZAp, M, K, Wv, Bk, Zm, Zd, X, Om, Jl, S6, rhs, u, od, w,
     zd, vec, Rt, eq, h1, h2, nu1, sv, T2, Rw, sc, cs, flags) = W
    a_g, k1, k2, d1, d2 = gains[0], gains[1], gains[2], gains[3], gains[4]
    nj = q.shape[0]
    m = nj - n
    r = n - 2
    pe = m + 1  # row of the tip in pts
    kinematics_lanes(q, jR, jt, jax, jtype, n, frame_R, frame_t, o, z, Rb, pts, R_e, cs)
    # wrist orientation R_w = Rb[n-1] @ frame_R[0]; columns x_w (shaft), y_w, z_w
    for a in range(3):
        for b in range(3):
            for ln in range(LANES):
                Rw[a, b, ln] = (Rb[n - 1, a, 0, ln] * frame_R[0, 0, b] + Rb[n - 1, a, 1, ln] * frame_R[0, 1, b]
                               + Rb[n - 1, a, 2, ln] * frame_R[0, 2, b])

    # velocities of the joint frames (recursive): w = angular velocity of body j, od = velocity of o_j
    for a in range(3):
        for ln in range(LANES):
            od[0, a, ln] = 0.0
            zd[0, a, ln] = 0.0
            w[0, a, ln] = z[0, a, ln] * qd[0, ln]
    for j in range(1, nj):
        for ln in range(LANES):
            wx, wy, wz = w[j - 1, 0, ln], w[j - 1, 1, ln], w[j - 1, 2, ln]
            cx, cy, cz = cross_into(wx, wy, wz, o[j, 0, ln] - o[j - 1, 0, ln], o[j, 1, ln] - o[j - 1, 1, ln],
                                    o[j, 2, ln] - o[j - 1, 2, ln])
            od[j, 0, ln] = od[j - 1, 0, ln] + cx
            od[j, 1, ln] = od[j - 1, 1, ln] + cy
            od[j, 2, ln] = od[j - 1, 2, ln] + cz
            cx, cy, cz = cross_into(wx, wy, wz, z[j, 0, ln], z[j, 1, ln], z[j, 2, ln])
            zd[j, 0, ln] = cx
            zd[j, 1, ln] = cy
            zd[j, 2, ln] = cz
            w[j, 0, ln] = wx + z[j, 0, ln] * qd[j, ln]
            w[j, 1, ln] = wy + z[j, 1, ln] * qd[j, ln]
            w[j, 2, ln] = wz + z[j, 2, ln] * qd[j, ln]
    # tip Jacobian J_e (6, nj) and V_e (in vec)
    for a in range(6):
        for ln in range(LANES):
            vec[a, ln] = 0.0
    for i in range(nj):
        for ln in range(LANES):
            cx, cy, cz = cross_into(z[i, 0, ln], z[i, 1, ln], z[i, 2, ln], pts[pe, 0, ln] - o[i, 0, ln],
                                    pts[pe, 1, ln] - o[i, 1, ln], pts[pe, 2, ln] - o[i, 2, ln])
            Je[0, i, ln] = cx
            Je[1, i, ln] = cy
            Je[2, i, ln] = cz
            Je[3, i, ln] = z[i, 0, ln]
            Je[4, i, ln] = z[i, 1, ln]
            Je[5, i, ln] = z[i, 2, ln]
        for a in range(6):
            for ln in range(LANES):
                vec[a, ln] += Je[a, i, ln] * qd[i, ln]
    for i in range(nj):
        for ln in range(LANES):
            ex, ey, ez = pts[pe, 0, ln] - o[i, 0, ln], pts[pe, 1, ln] - o[i, 1, ln], pts[pe, 2, ln] - o[i, 2, ln]
            ax, ay, az = cross_into(zd[i, 0, ln], zd[i, 1, ln], zd[i, 2, ln], ex, ey, ez)
            bx, by, bz = cross_into(z[i, 0, ln], z[i, 1, ln], z[i, 2, ln], vec[0, ln] - od[i, 0, ln],
                                    vec[1, ln] - od[i, 1, ln], vec[2, ln] - od[i, 2, ln])
            Jed[0, i, ln] = ax + bx
            Jed[1, i, ln] = ay + by
            Jed[2, i, ln] = az + bz
            Jed[3, i, ln] = zd[i, 0, ln]
            Jed[4, i, ln] = zd[i, 1, ln]
            Jed[5, i, ln] = zd[i, 2, ln]

    # constraint (eq 7): x_c, A, A_dot
    for ln in range(LANES):
        dx, dy, dz = pts[1, 0, ln] - p_c[0, ln], pts[1, 1, ln] - p_c[1, ln], pts[1, 2, ln] - p_c[2, ln]
        sc[_XC, ln] = Rw[0, 1, ln] * dx + Rw[1, 1, ln] * dy + Rw[2, 1, ln] * dz
        sc[_XC + 1, ln] = Rw[0, 2, ln] * dx + Rw[1, 2, ln] * dy + Rw[2, 2, ln] * dz
        ww0, ww1, ww2 = w[n - 1, 0, ln], w[n - 1, 1, ln], w[n - 1, 2, ln]  # wrist angular velocity
        sc[_YD, ln], sc[_YD + 1, ln], sc[_YD + 2, ln] = cross_into(ww0, ww1, ww2, Rw[0, 1, ln], Rw[1, 1, ln],
                                                                   Rw[2, 1, ln])
        sc[_ZD, ln], sc[_ZD + 1, ln], sc[_ZD + 2, ln] = cross_into(ww0, ww1, ww2, Rw[0, 2, ln], Rw[1, 2, ln],
                                                                   Rw[2, 2, ln])
    for i in range(n):
        for ln in range(LANES):
            ex, ey, ez = p_c[0, ln] - o[i, 0, ln], p_c[1, ln] - o[i, 1, ln], p_c[2, ln] - o[i, 2, ln]
            cx, cy, cz = cross_into(z[i, 0, ln], z[i, 1, ln], z[i, 2, ln], ex, ey, ez)
            A[0, i, ln] = Rw[0, 1, ln] * cx + Rw[1, 1, ln] * cy + Rw[2, 1, ln] * cz
            A[1, i, ln] = Rw[0, 2, ln] * cx + Rw[1, 2, ln] * cy + Rw[2, 2, ln] * cz
            # d/dt (z_i x (p_c - o_i)) = zd_i x (p_c - o_i) - z_i x od_i
            ax, ay, az = cross_into(zd[i, 0, ln], zd[i, 1, ln], zd[i, 2, ln], ex, ey, ez)
            bx, by, bz = cross_into(z[i, 0, ln], z[i, 1, ln], z[i, 2, ln], od[i, 0, ln], od[i, 1, ln], od[i, 2, ln])
            ax -= bx
            ay -= by
            az -= bz
            Ad[0, i, ln] = (sc[_YD, ln] * cx + sc[_YD + 1, ln] * cy + sc[_YD + 2, ln] * cz
                           + Rw[0, 1, ln] * ax + Rw[1, 1, ln] * ay + Rw[2, 1, ln] * az)
            Ad[1, i, ln] = (sc[_ZD, ln] * cx + sc[_ZD + 1, ln] * cy + sc[_ZD + 2, ln] * cz
                           + Rw[0, 2, ln] * ax + Rw[1, 2, ln] * ay + Rw[2, 2, ln] * az)
    # G = (A A^T)^-1, A^+ = A^T G (n, 2)
    for a in range(2):
        for b in range(2):
            for ln in range(LANES):
                G[a, b, ln] = 0.0
    for i in range(n):
        for ln in range(LANES):
            G[0, 0, ln] += A[0, i, ln] * A[0, i, ln]
            G[0, 1, ln] += A[0, i, ln] * A[1, i, ln]
            G[1, 1, ln] += A[1, i, ln] * A[1, i, ln]
    for ln in range(LANES):
        g00, g01, g11 = G[0, 0, ln], G[0, 1, ln], G[1, 1, ln]
        det = g00 * g11 - g01 * g01
        G[0, 0, ln] = g11 / det
        G[1, 1, ln] = g00 / det
        G[0, 1, ln] = -g01 / det
        G[1, 0, ln] = -g01 / det
    for i in range(n):
        for ln in range(LANES):
            Ap[i, 0, ln] = A[0, i, ln] * G[0, 0, ln] + A[1, i, ln] * G[1, 0, ln]
            Ap[i, 1, ln] = A[0, i, ln] * G[0, 1, ln] + A[1, i, ln] * G[1, 1, ln]
    # M = Z0 (I - A^+ A) = Z0 - (Z0 A^+) A (r, n); K = M M^T; eigenbasis (warm) -> H^{-1/2} and Z
    for i in range(r):
        for ln in range(LANES):
            ZAp[i, 0, ln] = 0.0
            ZAp[i, 1, ln] = 0.0
        for c in range(n):
            for ln in range(LANES):
                ZAp[i, 0, ln] += Z0[i, c, ln] * Ap[c, 0, ln]
                ZAp[i, 1, ln] += Z0[i, c, ln] * Ap[c, 1, ln]
        for j in range(n):
            for ln in range(LANES):
                M[i, j, ln] = Z0[i, j, ln] - ZAp[i, 0, ln] * A[0, j, ln] - ZAp[i, 1, ln] * A[1, j, ln]
    for i in range(r):
        for j in range(i, r):
            for ln in range(LANES):
                K[i, j, ln] = 0.0
            for c in range(n):
                for ln in range(LANES):
                    K[i, j, ln] += M[i, c, ln] * M[j, c, ln]
            for ln in range(LANES):
                K[j, i, ln] = K[i, j, ln]
    sym_eig_warm_lanes(K, Wv, Bk, X, cs, flags)  # X is free until below
    for a in range(r):
        for ln in range(LANES):
            sv[a, ln] = math.sqrt(Bk[a, a, ln])  # the singular values of M
    # Zm = W diag(1/s) W^T M  (X as scratch (r, n))
    for a in range(r):
        for j in range(n):
            for ln in range(LANES):
                X[a, j, ln] = 0.0
            for c in range(r):
                for ln in range(LANES):
                    X[a, j, ln] += Wv[c, a, ln] * M[c, j, ln]
            for ln in range(LANES):
                X[a, j, ln] /= sv[a, ln]
    for i in range(r):
        for j in range(n):
            for ln in range(LANES):
                Zm[i, j, ln] = 0.0
            for a in range(r):
                for ln in range(LANES):
                    Zm[i, j, ln] += Wv[i, a, ln] * X[a, j, ln]
    # X = Z0 A^+ A_dot Z^T (r, r): first T2 = A_dot Z^T (2, r), then Z0 A^+ T2
    for l_ in range(2):
        for a in range(r):
            for ln in range(LANES):
                T2[l_, a, ln] = 0.0
            for c in range(n):
                for ln in range(LANES):
                    T2[l_, a, ln] += Ad[l_, c, ln] * Zm[a, c, ln]
    for i in range(r):
        for a in range(r):
            for ln in range(LANES):
                X[i, a, ln] = ZAp[i, 0, ln] * T2[0, a, ln] + ZAp[i, 1, ln] * T2[1, a, ln]
    # Omega in the eigenbasis: Om' = W^T (X^T - X) W / (s_a + s_b), then Om = W Om' W^T
    for i in range(r):  # Om <- (X^T - X) W
        for b in range(r):
            for ln in range(LANES):
                Om[i, b, ln] = 0.0
            for j in range(r):
                for ln in range(LANES):
                    Om[i, b, ln] += (X[j, i, ln] - X[i, j, ln]) * Wv[j, b, ln]
    for a in range(r):  # Om' is skew: its upper triangle (in Bk)
        for ln in range(LANES):
            Bk[a, a, ln] = 0.0
        for b in range(a + 1, r):
            for ln in range(LANES):
                Bk[a, b, ln] = 0.0
            for i in range(r):
                for ln in range(LANES):
                    Bk[a, b, ln] += Wv[i, a, ln] * Om[i, b, ln]
            for ln in range(LANES):
                Bk[a, b, ln] /= sv[a, ln] + sv[b, ln]
                Bk[b, a, ln] = -Bk[a, b, ln]
    for a in range(r):  # X[:, :r] <- Om' W^T
        for j in range(r):
            for ln in range(LANES):
                X[a, j, ln] = 0.0
            for b in range(r):
                for ln in range(LANES):
                    X[a, j, ln] += Bk[a, b, ln] * Wv[j, b, ln]
    for i in range(r):  # Om = W Om' W^T is skew: its upper triangle
        for ln in range(LANES):
            Om[i, i, ln] = 0.0
        for j in range(i + 1, r):
            for ln in range(LANES):
                Om[i, j, ln] = 0.0
            for a in range(r):
                for ln in range(LANES):
                    Om[i, j, ln] += Wv[i, a, ln] * X[a, j, ln]
            for ln in range(LANES):
                Om[j, i, ln] = -Om[i, j, ln]
    # Z_dot = Om Z - (Z A_dot^T) A^{+T}, with Z A_dot^T (r, 2) formed once (ZAp is free now)
    for i in range(r):
        for ln in range(LANES):
            ZAp[i, 0, ln] = 0.0
            ZAp[i, 1, ln] = 0.0
        for c in range(n):
            for ln in range(LANES):
                ZAp[i, 0, ln] += Zm[i, c, ln] * Ad[0, c, ln]
                ZAp[i, 1, ln] += Zm[i, c, ln] * Ad[1, c, ln]
    for i in range(r):
        for j in range(n):
            for ln in range(LANES):
                Zd[i, j, ln] = -(ZAp[i, 0, ln] * Ap[j, 0, ln] + ZAp[i, 1, ln] * Ap[j, 1, ln])
            for a in range(r):
                for ln in range(LANES):
                    Zd[i, j, ln] += Om[i, a, ln] * Zm[a, j, ln]

    # h1 = A_dot qd_k + 2 a xdot_c + a^2 x_c ; h2 = Z_dot qd_k ; nu1 = Z qd_k  (u[0:2] as scratch for A qd_k)
    for l_ in range(2):
        for ln in range(LANES):
            h1[l_, ln] = 0.0
            u[l_, ln] = 0.0
        for c in range(n):
            for ln in range(LANES):
                h1[l_, ln] += Ad[l_, c, ln] * qd[c, ln]
                u[l_, ln] += A[l_, c, ln] * qd[c, ln]
        for ln in range(LANES):
            h1[l_, ln] += 2.0 * a_g * u[l_, ln] + a_g * a_g * sc[_XC + l_, ln]
    for i in range(r):
        for ln in range(LANES):
            h2[i, ln] = 0.0
            nu1[i, ln] = 0.0
        for c in range(n):
            for ln in range(LANES):
                h2[i, ln] += Zd[i, c, ln] * qd[c, ln]
                nu1[i, ln] += Zm[i, c, ln] * qd[c, ln]

    # path tracking (eqs 14-15): R~ = R_e R_d^T (R_d^T[c, b] = R_d[b, c])
    for a in range(3):
        for b in range(3):
            for ln in range(LANES):
                Rt[a, b, ln] = (R_e[a, 0, ln] * des[9 + 3 * b, ln] + R_e[a, 1, ln] * des[10 + 3 * b, ln]
                               + R_e[a, 2, ln] * des[11 + 3 * b, ln])
    orientation_error_lanes(Rt, eq)
    for a in range(3):
        for ln in range(LANES):
            sc[_OD + a, ln] = Rt[a, 0, ln] * des[18, ln] + Rt[a, 1, ln] * des[19, ln] + Rt[a, 2, ln] * des[20, ln]
            sc[_ODD + a, ln] = Rt[a, 0, ln] * des[21, ln] + Rt[a, 1, ln] * des[22, ln] + Rt[a, 2, ln] * des[23, ln]
            sc[_TE + a, ln] = pts[pe, a, ln] - des[a, ln]
    for ln in range(LANES):
        cx, cy, cz = cross_into(vec[3, ln], vec[4, ln], vec[5, ln], sc[_OD, ln], sc[_OD + 1, ln], sc[_OD + 2, ln])
        rhs[3, ln] = cx
        rhs[4, ln] = cy
        rhs[5, ln] = cz
    for a in range(3):
        for ln in range(LANES):
            rhs[a, ln] = des[6 + a, ln] - d1 * (vec[a, ln] - des[3 + a, ln]) - k1 * sc[_TE + a, ln]
            rhs[3 + a, ln] += (sc[_ODD + a, ln] - d2 * (vec[3 + a, ln] - sc[_OD + a, ln]) - k2 * eq[a, ln])
    # J_l = J_e blockdiag(Z^T, I) (6, r + m); J_l_dot nu = Jed_k Z^T nu1 + Je_k Zd^T nu1 + Jed_a qd_a
    for a in range(6):
        for b in range(r):
            for ln in range(LANES):
                Jl[a, b, ln] = 0.0
            for c in range(n):
                for ln in range(LANES):
                    Jl[a, b, ln] += Je[a, c, ln] * Zm[b, c, ln]
        for b in range(m):
            for ln in range(LANES):
                Jl[a, r + b, ln] = Je[a, n + b, ln]
    for c in range(n):  # u[c] = (Z^T nu1)[c]; od[c, 0] = (Zd^T nu1)[c] (od no longer needed)
        for ln in range(LANES):
            u[c, ln] = 0.0
            od[c, 0, ln] = 0.0
        for b in range(r):
            for ln in range(LANES):
                u[c, ln] += Zm[b, c, ln] * nu1[b, ln]
                od[c, 0, ln] += Zd[b, c, ln] * nu1[b, ln]
    for a in range(6):
        for c in range(n):
            for ln in range(LANES):
                rhs[a, ln] -= Jed[a, c, ln] * u[c, ln] + Je[a, c, ln] * od[c, 0, ln]
        for b in range(m):
            for ln in range(LANES):
                rhs[a, ln] -= Jed[a, n + b, ln] * qd[n + b, ln]
    # u = J_l^T (J_l J_l^T)^{-1} rhs
    nl = r + m
    for a in range(6):
        for b in range(a, 6):
            for ln in range(LANES):
                S6[a, b, ln] = 0.0
            for c in range(nl):
                for ln in range(LANES):
                    S6[a, b, ln] += Jl[a, c, ln] * Jl[b, c, ln]
            for ln in range(LANES):
                S6[b, a, ln] = S6[a, b, ln]
    chol_solve_lanes(S6, rhs, flags)
    for c in range(nl):
        for ln in range(LANES):
            u[c, ln] = 0.0
        for a in range(6):
            for ln in range(LANES):
                u[c, ln] += Jl[a, c, ln] * rhs[a, ln]
    # eq 8: qddot_k = -A^+ h1 + Z^T (u_c - h2); eq 13: qddot_a = u_a
    for c in range(n):
        for ln in range(LANES):
            out[c, ln] = -(Ap[c, 0, ln] * h1[0, ln] + Ap[c, 1, ln] * h1[1, ln])
        for b in range(r):
            for ln in range(LANES):
                out[c, ln] += Zm[b, c, ln] * (u[b, ln] - h2[b, ln])
    for b in range(m):
        for ln in range(LANES):
            out[n + b, ln] = u[r + b, ln]

    # errors for the metrics / exclusion rules, and the shaft axis for the repulsion
    for ln in range(LANES):
        x0, x1, x2 = Rw[0, 0, ln], Rw[1, 0, ln], Rw[2, 0, ln]
        dx = p_c[0, ln] - pts[0, 0, ln]
        dy = p_c[1, ln] - pts[0, 1, ln]
        dz = p_c[2, ln] - pts[0, 2, ln]
        along = x0 * dx + x1 * dy + x2 * dz
        ex = dx - x0 * along
        ey = dy - x1 * along
        ez = dz - x2 * along
        err[0, ln] = math.sqrt(ex * ex + ey * ey + ez * ez)
        te0, te1, te2 = sc[_TE, ln], sc[_TE + 1, ln], sc[_TE + 2, ln]
        err[1, ln] = math.sqrt(te0 * te0 + te1 * te1 + te2 * te2)
        err[2, ln] = math.sqrt(eq[0, ln] * eq[0, ln] + eq[1, ln] * eq[1, ln] + eq[2, ln] * eq[2, ln])
        axis[0, ln] = x0
        axis[1, ln] = x1
        axis[2, ln] = x2
