"""Weight sensitivity: F is affine in ``1/w`` (DIVIDE) or ``1/w^2`` (SCALE) of each weight, so the factor at which
another candidate overtakes the optimum is solved in closed form (no rollout: the stored per-step sets)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from ..metrics import CostWeights, Weighting, weight_contributions
from ..model import CandidateRecord


@dataclass(frozen=True)
class WeightInterval:
    """Over which factors of one weight the nominal optimum stays the optimum.

    ``low`` <= 1 <= ``high`` are factors of the weight's value (``value * factor``), within the studied
    ``factor_range``; ``low_runner_up`` / ``high_runner_up`` is the candidate id that takes over just beyond
    that edge, None when the optimum holds to the end of the range.
    """

    weight: str
    value: float
    factor_range: tuple[float, float]
    low: float
    high: float
    low_runner_up: int | None
    high_runner_up: int | None

    def to_json(self) -> dict[str, Any]:
        return {"weight": self.weight, "value": self.value, "factor_range": list(self.factor_range),
                "low_factor": self.low, "high_factor": self.high, "low_runner_up": self.low_runner_up,
                "high_runner_up": self.high_runner_up}


def check_factor_range(factor_range: Sequence[float]) -> tuple[float, float]:
    """``(low, high)`` of a weight-sensitivity range; ValueError unless 0 < low <= 1 <= high < inf."""
    low, high = (float(x) for x in factor_range)
    if not (0.0 < low <= 1.0 <= high and math.isfinite(high)):
        raise ValueError(f"weight_sensitivity.factor_range: need 0 < low <= 1 <= high, got {tuple(factor_range)}")
    return low, high


def weight_sensitivity(
    records: Sequence[CandidateRecord], weights: CostWeights, factor_range: tuple[float, float] = (0.1, 10.0),
) -> tuple[WeightInterval, ...]:
    """For each weight, the factor interval over which the least-F feasible record stays the optimum.

    Re-scoring only: with the weight scaled by ``s``, candidate k's F is ``r_k + c_k u(s)`` where ``c_k`` is
    that weight's contribution at ``s = 1`` (:func:`~.metrics.weight_contributions`) and ``u = 1/s`` (DIVIDE,
    eq 22) or ``1/s^2`` (SCALE, eq 23). Candidate k overtakes the optimum o where the two lines cross,
    ``u* = (r_o - r_k) / (c_k - c_o)``, i.e. ``s* = 1/u*`` or ``1/sqrt(u*)``; the nearest crossing below and
    above 1 are the interval's edges.

    Raises
    ------
    ValueError
        ``weight_sensitivity.factor_range`` not 0 < low <= 1 <= high, or no feasible record.
    """
    low_limit, high_limit = check_factor_range(factor_range)
    scored = [r for r in records if r.cost is not None and math.isfinite(r.cost.f)]
    if not scored:
        raise ValueError("weight_sensitivity: no feasible candidate to compare")
    best = min(scored, key=lambda r: (r.cost.f, r.candidate_id))  # type: ignore[union-attr]
    shares = {r.candidate_id: weight_contributions(r.sets, weights) for r in scored}
    intervals = []
    for name in weights:
        kind, c_o = shares[best.candidate_id][name]
        r_o = best.cost.f - c_o  # type: ignore[union-attr]
        low, high = low_limit, high_limit
        low_by: int | None = None
        high_by: int | None = None
        for record in scored:
            if record.candidate_id == best.candidate_id:
                continue
            c_k = shares[record.candidate_id][name][1]
            r_k = record.cost.f - c_k  # type: ignore[union-attr]
            if c_k == c_o:
                continue  # parallel lines: never cross
            u = (r_o - r_k) / (c_k - c_o)
            if not u > 0.0:
                continue
            s = 1.0 / u if kind is Weighting.DIVIDE else 1.0 / math.sqrt(u)
            if s < 1.0 and s > low:
                low, low_by = s, record.candidate_id
            elif s > 1.0 and s < high:
                high, high_by = s, record.candidate_id
            elif s == 1.0:  # a tie at the nominal weights: the interval is the point 1 on that side
                if c_k > c_o:
                    low, low_by = 1.0, record.candidate_id  # k's F falls slower as s grows: k wins below
                else:
                    high, high_by = 1.0, record.candidate_id
        intervals.append(WeightInterval(weight=name, value=weights[name], factor_range=(low_limit, high_limit),
                                        low=low, high=high, low_runner_up=low_by, high_runner_up=high_by))
    return tuple(intervals)
