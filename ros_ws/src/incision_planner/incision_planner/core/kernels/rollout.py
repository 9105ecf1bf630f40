"""The whole per-step loop of one candidate (:func:`rollout`), in the order of the reference rollout, and
:func:`repulse_sequence` (the repulsion over a given pose sequence, for the checks).

Part of the fast engine's kernels (:mod:`.kernels`); arrays are float64 in the robot base frame.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import numpy as np
from numba import njit

from .admittance import eval_step
from .isotropy import isotropy_warm
from .options import (
    I_BREAK_RCM,
    I_BREAK_TIP,
    I_DONE,
    I_FALLBACK,
    I_MAX_ORIENT,
    I_MAX_RCM,
    I_MAX_TIP,
    I_MIN_DIST,
    I_MIN_LINK,
    I_REFRESHES,
    I_STATUS,
    I_VISITS,
    KERNEL,
    ST_FEASIBLE,
    ST_NONFINITE,
    ST_PENETRATION,
    ST_SINGULAR,
    ST_TRACKING,
)
from .repulsion import exact_min_distance, pressure_sum, repulse


# ----------------------------------------------------------------------------------------- the rollout
@njit(**KERNEL, nogil=True)
def rollout(q0, p_c, Z0, gains, des, dt, transient_steps, record_every, tip_bound, rcm_bound,
            jR, jt, jax, jtype, n, m, frame_R, frame_t, W, RW,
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
    nj = n + m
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
        rcm, tip, orient = eval_step(q, qd, des, phi, p_c, Z0, gains, jR, jt, jax, jtype, n, m, frame_R, frame_t,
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


#: The chain shapes ``(n, m)`` (arm joints, tool joints) whose rollout is compiled for the shape
#: (:func:`rollout_for`): the registry's arms (core/robots.py: 7 and 6 joints) with the default 2-joint tool.
#: ``make setup`` compiles them and the generic :func:`rollout`, which any other shape (a custom tool) runs, so
#: that no plan waits for a compile (tests/core/test_fast_engine.py holds the registry to this set).
SPECIALISED_SHAPES = frozenset({(7, 2), (6, 2)})


def generic_rollout(n: int, m: int) -> Callable[..., int]:
    """:func:`rollout` for a chain of ``n`` arm and ``m`` tool joints with the arguments of :func:`rollout_for`
    (``n`` and ``m`` run-time values: one compiled kernel for every shape)."""
    def rollout_nm(*args: object) -> int:
        # n, m come after jtype, the 14th argument; numba's Dispatcher types __call__ without arguments
        return rollout(*args[:14], n, m, *args[14:])  # type: ignore[call-arg]

    return rollout_nm


@functools.cache
def rollout_for(n: int, m: int) -> Callable[..., int]:
    """:func:`rollout` for a chain of ``n`` arm and ``m`` tool joints: the same arguments without ``n`` and
    ``m``; for the :data:`SPECIALISED_SHAPES` compiled with them as constants, else :func:`generic_rollout`.

    Why: with ``n`` and ``m`` known to the compiler every loop over joints, links and the ``r = n - 2``
    null-space rows has a constant trip count, which LLVM unrolls and vectorises (measured on the built-in
    chain: ``eval_step`` 3.9 -> 2.4 us). The closure's constants are part of numba's cache key, so each shape
    compiles once and is cached with the rest of the kernels.
    """
    if (n, m) not in SPECIALISED_SHAPES:
        return generic_rollout(n, m)

    @njit(**KERNEL, nogil=True)
    def rollout_nm(q0, p_c, Z0, gains, des, dt, transient_steps, record_every, tip_bound, rcm_bound,
                   jR, jt, jax, jtype, frame_R, frame_t, W, RW,
                   d_c, d_0, k_rep, cloud, lo, hi, start, end, left, right, margin, buf_p, buf_d,
                   center, rho, forces, k_delta, k_kappa, rec_q, seg_hist, info):
        return rollout(q0, p_c, Z0, gains, des, dt, transient_steps, record_every, tip_bound, rcm_bound,
                       jR, jt, jax, jtype, n, m, frame_R, frame_t, W, RW,
                       d_c, d_0, k_rep, cloud, lo, hi, start, end, left, right, margin, buf_p, buf_d,
                       center, rho, forces, k_delta, k_kappa, rec_q, seg_hist, info)

    return rollout_nm


@njit(**KERNEL)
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
