"""A bounding-volume hierarchy over the forbidden cloud (M, 3), base frame, metres: build, range query
about a segment, nearest point to a segment.

Part of the fast engine's kernels (:mod:`.kernels`); arrays are float64 in the robot base frame.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .options import KERNEL


# ------------------------------------------------------------------------------------- cloud hierarchy
@njit(**KERNEL)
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


@njit(**KERNEL, inline="always")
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


@njit(**KERNEL, inline="always")
def _point_seg_dist(px, py, pz, a0, a1, a2, ab0, ab1, ab2, inv_ab2):
    """Distance from p to the segment a + t ab, exactly as proximity.generalized_repulsive_force."""
    t = ((px - a0) * ab0 + (py - a1) * ab1 + (pz - a2) * ab2) * inv_ab2
    t = min(max(t, 0.0), 1.0)
    rx = a0 + t * ab0 - px
    ry = a1 + t * ab1 - py
    rz = a2 + t * ab2 - pz
    return math.sqrt(rx * rx + ry * ry + rz * rz)


@njit(**KERNEL)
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


@njit(**KERNEL, inline="always")
def _swap_entries(d, p, link, i, j):
    t = d[link, i]
    d[link, i] = d[link, j]
    d[link, j] = t
    for c in range(3):
        t = p[link, c, i]
        p[link, c, i] = p[link, c, j]
        p[link, c, j] = t


@njit(**KERNEL)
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


@njit(**KERNEL)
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
