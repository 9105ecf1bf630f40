"""Does the decision hold at a finer time step? The best K candidates re-run at dt/2 (2N steps, the same path
duration t_o), scored with the plan's weights, and compared with the plan at dt: the optimum, the order of the
runners-up, the weight-sensitivity intervals' ends, and how far each F moved.

Why: the integration is first order in dt (semi-implicit Euler, doc/design.md), so each F sits O(dt) from its
dt -> 0 limit; where two candidates are within that distance, the decision is the integrator's, not the
anatomy's. Halving dt halves that error: what changes between dt and dt/2 is about what the plan's dt still gets
wrong.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..model import CandidateRecord, PlanRanking, RolloutResult, Scene, SimulationSettings
from ..search import record_from_rollout
from .common import json_number
from .weights import WeightInterval, weight_sensitivity

__all__ = ["CONVERGENCE_CANDIDATES", "ConvergenceCheck", "convergence_from_rollouts", "convergence_jobs",
           "halved_step", "run_convergence"]

#: candidates re-run by default: the best few are the ones a small change of F can reorder
CONVERGENCE_CANDIDATES = 5


def halved_step(settings: SimulationSettings) -> SimulationSettings:
    """``settings`` at dt/2 over the same duration: 2N steps, every (2 record_every)-th state recorded (the same
    recorded times)."""
    return replace(settings, dt=settings.dt / 2.0, steps=2 * settings.steps, record_every=2 * settings.record_every)


def best_feasible(plan: PlanRanking, limit: int) -> list[int]:
    """The ids of the ``limit`` feasible candidates of least F (ties by id), best first."""
    feasible = sorted((r for r in plan.candidates if r.cost is not None and math.isfinite(r.cost.f)),
                      key=lambda r: (r.cost.f, r.candidate_id))  # type: ignore[union-attr]
    return [r.candidate_id for r in feasible[:limit]]


def checked_candidates(plan: PlanRanking, limit: int, factor_range: tuple[float, float] = (0.1, 10.0)) -> list[int]:
    """The candidates the check re-runs, best F at dt first: the ``limit`` best feasible ones and every runner-up
    that ends a weight interval at dt (so that each interval's end is compared between two candidates both at
    dt/2, not one at dt/2 against one at dt)."""
    if limit < 1:
        raise ValueError(f"convergence.candidates: must be >= 1, got {limit}")
    ids = best_feasible(plan, limit)
    if ids:
        for interval in weight_sensitivity(plan.candidates, plan.weights, factor_range):
            ids += [c for c in (interval.low_runner_up, interval.high_runner_up) if c is not None and c not in ids]
    f_of = {r.candidate_id: r.cost.f for r in plan.candidates if r.cost is not None}
    return sorted(ids, key=lambda c: (f_of[c], c))


def convergence_jobs(scene: Scene, plan: PlanRanking, limit: int = CONVERGENCE_CANDIDATES,
                     factor_range: tuple[float, float] = (0.1, 10.0)) -> list[tuple[int, Scene, np.ndarray]]:
    """(candidate id, the scene at dt/2, the point (3,)) of :func:`checked_candidates`, best first."""
    half = replace(scene, settings=halved_step(scene.settings))
    return [(cid, half, np.asarray(scene.candidates.points[cid], float))
            for cid in checked_candidates(plan, limit, factor_range)]


@dataclass(frozen=True)
class ConvergenceCheck:
    """The plan at dt against its best candidates (and its weight intervals' runners-up) at dt/2.

    candidates : their ids, best first at dt.   f_dt, f_half_dt : their F at dt and dt/2 (NaN: not feasible
    at dt/2).   optimum_holds : the optimum at dt is the least F at dt/2 (and feasible there).
    order_holds : the candidates keep their order at dt/2.   outcomes_hold : each stays feasible.
    max_relative_f_change : max |F(dt/2) - F(dt)| / |F(dt)|.   intervals_dt / intervals_half_dt : the weight
    intervals over the plan's records, then with these candidates' records at dt/2 (the others as at dt: every
    candidate that ends an interval at dt is among these).
    """

    dt: float
    candidates: tuple[int, ...]
    f_dt: tuple[float, ...]
    f_half_dt: tuple[float, ...]
    outcomes_half_dt: tuple[str, ...]
    optimum_holds: bool
    order_holds: bool
    outcomes_hold: bool
    max_relative_f_change: float
    intervals_dt: tuple[WeightInterval, ...]
    intervals_half_dt: tuple[WeightInterval, ...]

    @property
    def intervals_hold(self) -> bool:
        """Each weight interval keeps the runner-up that ends it on each side."""
        return all(a.low_runner_up == b.low_runner_up and a.high_runner_up == b.high_runner_up
                   for a, b in zip(self.intervals_dt, self.intervals_half_dt, strict=True))

    @property
    def holds(self) -> bool:
        return self.optimum_holds and self.order_holds and self.outcomes_hold and self.intervals_hold

    def to_json(self) -> dict[str, Any]:
        ends = []
        for a, b in zip(self.intervals_dt, self.intervals_half_dt, strict=True):
            ends.append({"weight": a.weight, "low_factor_dt": a.low, "low_factor_half_dt": b.low,
                         "high_factor_dt": a.high, "high_factor_half_dt": b.high,
                         "low_runner_up_dt": a.low_runner_up, "low_runner_up_half_dt": b.low_runner_up,
                         "high_runner_up_dt": a.high_runner_up, "high_runner_up_half_dt": b.high_runner_up,
                         "low_relative_change": _relative(b.low, a.low),
                         "high_relative_change": _relative(b.high, a.high)})
        return {"dt_s": self.dt, "half_dt_s": self.dt / 2.0, "candidates": list(self.candidates),
                "f_dt": [json_number(f) for f in self.f_dt], "f_half_dt": [json_number(f) for f in self.f_half_dt],
                "outcomes_half_dt": list(self.outcomes_half_dt),
                "relative_f_change": [json_number(_relative(b, a))
                                      for a, b in zip(self.f_dt, self.f_half_dt, strict=True)],
                "max_relative_f_change": json_number(self.max_relative_f_change),
                "optimum_holds": self.optimum_holds, "order_holds": self.order_holds,
                "outcomes_hold": self.outcomes_hold, "intervals_hold": self.intervals_hold, "holds": self.holds,
                "weight_interval_ends": ends}

    def describe(self) -> str:
        """One line: what holds at dt/2 and how far F moved."""
        verdict = "holds" if self.holds else "does NOT hold"
        parts = [f"optimum {'kept' if self.optimum_holds else 'changed'}",
                 f"order {'kept' if self.order_holds else 'changed'}",
                 f"outcomes {'kept' if self.outcomes_hold else 'changed'}",
                 f"weight-interval runners-up {'kept' if self.intervals_hold else 'changed'}"]
        return (f"convergence at dt/2 = {self.dt / 2:g} s over {len(self.candidates)} candidates: the decision "
                f"{verdict} ({', '.join(parts)}); F moved by at most {100 * self.max_relative_f_change:.3f} %")


def _relative(new: float, old: float) -> float:
    return abs(new - old) / abs(old) if old else (0.0 if new == old else math.inf)


def convergence_from_rollouts(plan: PlanRanking, scene: Scene, candidates: Sequence[int],
                              outcomes: Sequence[RolloutResult], factor_range: tuple[float, float] = (0.1, 10.0)
                              ) -> ConvergenceCheck:
    """The check from the dt/2 rollouts of ``candidates`` (best first at dt), whoever ran them; ``scene`` is the
    plan's (its dt and the candidates' indices)."""
    if len(outcomes) != len(candidates):
        raise ValueError(f"convergence: {len(outcomes)} rollouts for {len(candidates)} candidates")
    by_id = {r.candidate_id: r for r in plan.candidates}
    half: dict[int, CandidateRecord] = {
        cid: record_from_rollout(cid, scene.candidates.indices[cid], result, plan.weights)
        for cid, result in zip(candidates, outcomes, strict=True)}
    f_dt = tuple(by_id[c].cost.f for c in candidates)  # type: ignore[union-attr]
    f_half = tuple(half[c].cost.f if half[c].cost is not None else math.nan for c in candidates)  # type: ignore[union-attr]
    outcomes_hold = all(math.isfinite(f) for f in f_half)
    f_of = dict(zip(candidates, f_half, strict=True))
    order_half = sorted((c for c in candidates if math.isfinite(f_of[c])), key=lambda c: (f_of[c], c))
    optimum_holds = bool(order_half) and order_half[0] == plan.optimal_id
    records_half = [half.get(r.candidate_id, r) for r in plan.candidates]
    intervals_dt = weight_sensitivity(plan.candidates, plan.weights, factor_range) if candidates else ()
    intervals_half = weight_sensitivity(records_half, plan.weights, factor_range) if candidates else ()
    changes = [_relative(b, a) for a, b in zip(f_dt, f_half, strict=True) if math.isfinite(b)]
    return ConvergenceCheck(
        dt=scene.settings.dt, candidates=tuple(candidates), f_dt=f_dt, f_half_dt=f_half,
        outcomes_half_dt=tuple(o.outcome.label for o in outcomes), optimum_holds=optimum_holds,
        order_holds=outcomes_hold and order_half == list(candidates), outcomes_hold=outcomes_hold,
        max_relative_f_change=max(changes, default=math.nan), intervals_dt=intervals_dt,
        intervals_half_dt=intervals_half)


def run_convergence(scene: Scene, plan: PlanRanking, *, run: Callable[[list[tuple[Scene, np.ndarray]]],
                    list[RolloutResult]], limit: int = CONVERGENCE_CANDIDATES,
                    factor_range: tuple[float, float] = (0.1, 10.0)) -> ConvergenceCheck:
    """Re-run the ``limit`` best feasible candidates of ``plan`` at dt/2 with ``run`` and compare."""
    jobs = convergence_jobs(scene, plan, limit, factor_range)
    outcomes = run([(job_scene, point) for _, job_scene, point in jobs])
    return convergence_from_rollouts(plan, scene, [cid for cid, _, _ in jobs], outcomes, factor_range)
