"""The arm's joint position and velocity limits along a rollout's recorded trajectory (checks a real arm needs).

Both engines record the joint positions every ``record_every`` steps (``RolloutResult.joint_positions``); this
module reads that trajectory after the rollout, so that one implementation serves both engines. The velocity is
the finite difference of consecutive recorded positions (the mean velocity over ``record_every * dt``).

The limits are the arm model's: a URDF's ``<limit lower upper velocity>``, the KUKA LWR4+ datasheet's for the DH
model (``robots.KUKA_LWR4_LIMITS_DEG``, ``KUKA_LWR4_VELOCITY_LIMITS_DEG_S``). The tool joints have none.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LimitReport:
    """The margins of one trajectory to the arm's limits, and the first recorded sample beyond one.

    Attributes
    ----------
    position_margin_rad : float
        ``min over samples k and arm joints i of min(q_ki - lower_i, upper_i - q_ki)``, radians; negative when a
        joint is beyond a limit; NaN without samples.
    velocity_margin_rad_s : float
        ``min over intervals and arm joints of (v_max_i - |qdot_ki|)``, rad/s; inf when no joint has a finite
        limit, NaN with fewer than two samples.
    position_violation, velocity_violation : (int, int) or None
        (sample index k, joint index i) of the first sample beyond a position limit / the first interval beyond a
        velocity limit (the interval k -> k + 1 is reported as k + 1, the sample where the speed was reached).
    """

    position_margin_rad: float
    velocity_margin_rad_s: float
    position_violation: tuple[int, int] | None
    velocity_violation: tuple[int, int] | None


def _first(violated: np.ndarray) -> tuple[int, int] | None:
    """(row, column) of the first True of a (K, n) mask in row order, or None."""
    rows = np.flatnonzero(violated.any(axis=1))
    if not len(rows):
        return None
    k = int(rows[0])
    return k, int(np.flatnonzero(violated[k])[0])


def limit_report(
    times: np.ndarray, arm_positions: np.ndarray, lower: np.ndarray, upper: np.ndarray, velocity: np.ndarray,
) -> LimitReport:
    """The margins of a recorded arm trajectory to its joint limits.

    Parameters
    ----------
    times : (K,) s, increasing.
    arm_positions : (K, n) arm joint positions, radians (the tool joints left out).
    lower, upper : (n,) position limits, radians.
    velocity : (n,) velocity limits, rad/s (inf: unlimited).

    Returns
    -------
    LimitReport
    """
    q = np.asarray(arm_positions, dtype=float)
    if q.ndim != 2 or not len(q):
        return LimitReport(math.nan, math.nan, None, None)
    margins = np.minimum(q - lower, upper - q)
    position_margin = float(margins.min())
    position_violation = _first(margins < 0.0)
    if len(q) < 2:
        return LimitReport(position_margin, math.nan, position_violation, None)
    speeds = np.abs(np.diff(q, axis=0)) / np.diff(np.asarray(times, dtype=float))[:, None]
    spare = np.asarray(velocity, dtype=float) - speeds
    velocity_violation = _first(spare < 0.0)
    if velocity_violation is not None:
        velocity_violation = (velocity_violation[0] + 1, velocity_violation[1])
    return LimitReport(position_margin, float(spare.min()), position_violation, velocity_violation)
