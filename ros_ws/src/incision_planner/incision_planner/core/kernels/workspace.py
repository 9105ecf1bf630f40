"""The preallocated work arrays of :func:`.admittance.eval_step` and :func:`.rollout.rollout` (plain numpy:
made once per thread, reset before each rollout).

Part of the fast engine's kernels (:mod:`.kernels`); arrays are float64 in the robot base frame.
"""

from __future__ import annotations

import numpy as np

from .isotropy import EXT_ROWS
from .options import LANES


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


def make_lane_workspace(n: int, m: int) -> tuple[np.ndarray, ...]:
    """Work arrays of :func:`.lanes.eval_step_lanes`: those of :func:`make_workspace` with a trailing lane axis
    (``LANES``), the eigenbases starting at the identity in every lane, then the lane kernel's own scratch
    (singular values, ``A_dot Z^T``, ``R_w``, per-lane scalars, rotations, flags). Reset with
    :func:`reset_workspace` from a fresh copy to restart every lane's warm start."""
    nj = n + m
    r = n - 2
    L = LANES

    def f(*shape: int) -> np.ndarray:
        return np.zeros((*shape, L))

    bases = np.repeat(np.eye(r)[:, :, None], L, axis=2)
    return (
        f(nj, 3), f(nj, 3), f(nj, 3, 3), f(m + 2, 3), f(3, 3),  # o z Rb pts R_e
        f(6, nj), f(6, nj),  # Je Jed
        f(2, n), f(2, n), f(2, 2), f(n, 2), f(r, 2),  # A Ad G Ap ZAp
        f(r, n), f(r, r), bases, f(r, r),  # M K Wv Bk
        f(r, n), f(r, n), f(r, max(r, n)), f(r, r),  # Zm Zd X Om
        f(6, r + m), f(6, 6), f(6), f(max(nj, r + m)),  # Jl S6 rhs u
        f(nj, 3), f(nj, 3), f(nj, 3), f(6), f(3, 3), f(3),  # od w zd vec Rt eq
        f(2), f(r), f(r), f(r), f(2, r), f(3, 3), f(20), f(2),  # h1 h2 nu1 sv T2 Rw sc cs
        np.zeros(L, np.int64),  # flags
    )


def make_rollout_workspace(n: int, m: int) -> tuple[np.ndarray, ...]:
    """The per-candidate state and scratch of :func:`rollout` beyond :func:`make_workspace`: ``q, qd, qdd``
    (nj,), the cull state ``ref`` (m + 1, 2, 3) and ``cnt`` (m + 1,) int, the traversal / sort ``stack``
    (256,) int, ``rinfo`` (5,), ``fout`` (4 + m,), the isotropy state ``JJ, V6, B6, T6`` (6, 6), ``ext``
    (``EXT_ROWS``, 6), ``piv`` (6,) int, ``xw`` (3,) and the fallback's ``lb`` (m + 1,), ``last`` (m + 1, 2, 3).
    Made once per thread and reused (:func:`reset_workspace` restores it before each rollout)."""
    nj = n + m
    f = np.zeros
    return (
        f(nj), f(nj), f(nj), np.full((m + 1, 2, 3), np.nan), f(m + 1, np.int64), f(256, np.int64),  # q .. stack
        f(5), f(4 + m), f((6, 6)), np.eye(6), f((6, 6)), f((6, 6)),  # rinfo fout JJ V6 B6 T6
        np.full((EXT_ROWS, 6), np.nan), f(6, np.int64), f(3), f(m + 1), f((m + 1, 2, 3)),  # ext piv xw lb last
    )


def reset_workspace(work: tuple[np.ndarray, ...], fresh: tuple[np.ndarray, ...]) -> None:
    """Copy the arrays of ``fresh`` (as :func:`make_workspace` / :func:`make_rollout_workspace` made them)
    over the reused ``work``, so that a rollout on ``work`` gives the result of one on new arrays, bit for bit
    (the warm-started bases start at the identity, the cull and eigenvector markers at NaN)."""
    for a, b in zip(work, fresh, strict=True):
        np.copyto(a, b)
