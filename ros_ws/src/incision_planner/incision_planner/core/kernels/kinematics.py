"""Forward kinematics of the serial chain (arm + tool joints) from the Pinocchio model's joint placements,
and the geometric Jacobian columns ``[z_i x (p - o_i); z_i]``; base frame {0}, metres, radians.

Part of the fast engine's kernels (:mod:`.kernels`); arrays are float64 in the robot base frame.
"""

from __future__ import annotations

import math

from numba import njit

from .options import KERNEL


# --------------------------------------------------------------------------------------------- kinematics
@njit(**KERNEL)
def kinematics(q, jR, jt, jax, jtype, n, m, frame_R, frame_t, o, z, Rb, pts, R_e):
    """Forward kinematics of the serial chain.

    Parameters
    ----------
    q : (nj,) joint positions, nj = n + m.
    jR, jt : (nj, 3, 3), (nj, 3) placement of joint j in its parent joint frame (Pinocchio jointPlacements).
    jax : (nj, 3) unit joint axis in the joint frame; jtype : (nj,) 0/1/2 = x/y/z axis, 3 = general axis.
    n : number of arm joints (the wrist and the shaft end hang on joint n-1, link k's end on joint n+k-1).
    m : number of tool joints. ``n`` and ``m`` size every loop (not the arrays' shapes): called with literal
        ``n, m`` (the rollout's), the loops have constant trip counts that the compiler unrolls.
    frame_R, frame_t : (m + 2, 3, 3), (m + 2, 3) placements of [wrist, shaft end, link 1 end .. link m end]
        in their parent joint frames.

    Outputs (written in place, base frame)
    --------------------------------------
    o : (nj, 3) joint origins;  z : (nj, 3) joint axes;  Rb : (nj, 3, 3) joint frame orientations.
    pts : (m + 2, 3) [p_w, p_s, p_1, ..., p_m = p_e];  R_e : (3, 3) tip orientation.
    The wrist orientation is ``Rb[n - 1] @ frame_R[0]``.
    """
    nj = n + m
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
