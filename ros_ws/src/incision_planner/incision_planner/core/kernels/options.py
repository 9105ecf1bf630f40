"""Status codes, the info vector's layout, the task size and the compiler options of every kernel.

Part of the fast engine's kernels (:mod:`.kernels`); arrays are float64 in the robot base frame.
"""

from __future__ import annotations

from typing import Literal, TypedDict

from . import cache

# Before any kernel is decorated (every module of this folder imports this one first): one cache for the folder.
cache.install()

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

EPS = 2.220446049250313e-16
# Rows of J_e: the size of the task-space matrices (J_l J_l^T, J_e J_e^T). Their kernels loop to this constant
# rather than to ``shape[0]`` so that LLVM unrolls and vectorises the loops (the same operations in the same
# order, so the same results): measured, isotropy_warm 4.1 -> 1.9 us per call.
TASK = 6
# Candidates advanced together by the lane kernels (:mod:`.lanes`): the trailing axis of their arrays; loops over
# it are innermost and run to this constant (4 doubles: one AVX2 register).
LANES = 4

#: Compiler options of every kernel, measured on the built-in scene (interleaved runs of 6 candidates): 11.9-19.9
#: against 12.8-23.1 us per step, 7-25% less in each pair.
#: * fastmath without "nnan" and "ninf": fused multiply-adds, re-associated (so vectorised) sums, reciprocals,
#:   no signed zeros. NaN and Inf keep their meaning: the exclusion rules test ``math.isfinite``. The results
#:   move by rounding only (the engines' agreement is tested at 1e-6 relative; they differ by ~1e-10).
#: * error_model "numpy": a division by zero gives inf or NaN, which those rules exclude, instead of a check
#:   and a Python exception on every division.
class KernelOptions(TypedDict):
    cache: bool
    error_model: Literal["python", "numpy"]
    fastmath: set[str]


KERNEL: KernelOptions = {"cache": True, "error_model": "numpy", "fastmath": {"contract", "reassoc", "nsz", "arcp"}}
