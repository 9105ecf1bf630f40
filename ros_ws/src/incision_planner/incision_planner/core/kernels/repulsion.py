"""The culled repulsion of eqs 18-21 (:func:`repulse`), the pressure sum of eq 23 and the exact minimum
distance of a rollout that never came near the cloud.

Part of the fast engine's kernels (:mod:`.kernels`); arrays are float64 in the robot base frame.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .algebra import cross_into
from .bvh import bvh_nearest, bvh_range
from .options import KERNEL


# ---------------------------------------------------------------------------------- repulsion (18-21)
@njit(**KERNEL)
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
                cx, cy, cz = cross_into(qx - p_c[0], qy - p_c[1], qz - p_c[2], ffx, ffy, ffz)
                sx += cx
                sy += cy
                sz += cz
        fout[0] += x_w[0] * fx + x_w[1] * fy + x_w[2] * fz
        fout[1] += sx
        fout[2] += sy
        fout[3] += sz
        if k >= 1 and (fx != 0.0 or fy != 0.0 or fz != 0.0):
            # moment about p_k (end of link k): S_k + (p_c - p_k) x F_k; then J_k^T [F_k; M_k]
            cx, cy, cz = cross_into(p_c[0] - b0, p_c[1] - b1, p_c[2] - b2, fx, fy, fz)
            mx, my, mz = sx + cx, sy + cy, sz + cz
            for j in range(k):  # tool joint j (0-based) moves link k's end
                jj = n + j
                vx, vy, vz = cross_into(z[jj, 0], z[jj, 1], z[jj, 2], b0 - o[jj, 0], b1 - o[jj, 1],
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


@njit(**KERNEL)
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


@njit(**KERNEL)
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
