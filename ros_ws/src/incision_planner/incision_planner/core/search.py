"""Evaluate candidate incisions, exclude the infeasible ones with their reason, rank by F (eq 26).

The scoring is separated from the simulation: a :class:`CandidateRecord` keeps the per-step sets of its
rollout, so :func:`rescore` applies other weights without simulating again.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from .engines import RolloutFunction, reference_rollout
from .metrics import CostTerms, CostWeights, StepSets, cost_terms
from .plan import plan_settings
from .rollout import Outcome, RolloutResult
from .scene import Scene


@dataclass(frozen=True)
class CandidateRecord:
    """One candidate's evaluation.

    candidate_id : position in the plan's candidate list.  index : (i, j) grid index or (-1, -1).
    point : (3,) base frame, metres.  outcome / reason_text : feasibility and why.
    cost : CostTerms, or None when excluded.  sets : the rollout's per-step sets (for re-scoring).
    max_rcm_error_m, max_tip_error_m, min_forbidden_distance_m, steps_done, elapsed_s : rollout summaries.
    joint_limit_margin_rad, joint_velocity_margin_rad_s : the arm's margins to its joint limits (rad, rad/s).
    """

    candidate_id: int
    index: tuple[int, int]
    point: np.ndarray
    outcome: Outcome
    reason_text: str
    cost: CostTerms | None
    sets: StepSets
    max_rcm_error_m: float
    max_tip_error_m: float
    min_forbidden_distance_m: float
    steps_done: int
    elapsed_s: float
    joint_limit_margin_rad: float = math.nan
    joint_velocity_margin_rad_s: float = math.nan

    @property
    def feasible(self) -> bool:
        return self.outcome is Outcome.FEASIBLE


@dataclass(frozen=True)
class PlanResult:
    """All candidates of a plan and the optimum (``optimal_id`` is None when no candidate is feasible)."""

    candidates: tuple[CandidateRecord, ...]
    optimal_id: int | None
    weights: CostWeights
    settings: dict[str, Any]
    wall_time_s: float

    @property
    def optimal(self) -> CandidateRecord | None:
        return None if self.optimal_id is None else self.candidates[self.optimal_id]

    def exclusion_counts(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for record in self.candidates:
            if not record.feasible:
                counts[record.outcome.label] = counts.get(record.outcome.label, 0) + 1
        return counts


def record_from_rollout(
    candidate_id: int, index: Sequence[int], result: RolloutResult, weights: CostWeights
) -> CandidateRecord:
    """Score one rollout (F only for a feasible candidate)."""
    cost = cost_terms(result.sets, weights) if result.feasible else None
    return CandidateRecord(
        candidate_id=candidate_id, index=(int(index[0]), int(index[1])), point=np.asarray(result.point, float),
        outcome=result.outcome, reason_text=result.reason_text, cost=cost, sets=result.sets,
        max_rcm_error_m=result.max_rcm_error_m, max_tip_error_m=result.max_tip_error_m,
        min_forbidden_distance_m=result.min_forbidden_distance_m, steps_done=result.steps_done,
        elapsed_s=result.elapsed_s, joint_limit_margin_rad=result.joint_limit_margin_rad,
        joint_velocity_margin_rad_s=result.joint_velocity_margin_rad_s,
    )


def rank(records: Sequence[CandidateRecord]) -> int | None:
    """Id of the feasible candidate with the least F (the first one on a tie), or None."""
    best: int | None = None
    for position, record in enumerate(records):
        if record.cost is None or not math.isfinite(record.cost.f):
            continue
        if best is None or record.cost.f < records[best].cost.f:  # type: ignore[union-attr]
            best = position
    return best


def rescore(plan: PlanResult, weights: CostWeights) -> PlanResult:
    """The same plan scored with other weights, from the stored per-step sets (no simulation)."""
    records = tuple(
        replace(r, cost=cost_terms(r.sets, weights) if r.feasible else None) for r in plan.candidates
    )
    return replace(plan, candidates=records, optimal_id=rank(records), weights=weights)


# The engine and the distinct scenes of a run_rollouts call, set once in each worker process by the pool's
# initializer: a job is then (scene index, point), not a pickled scene (~200 kB for the built-in one) per job.
_WORKER_JOBS: tuple[RolloutFunction, Sequence[Scene]] | None = None


def _init_worker(rollout: RolloutFunction, scenes: Sequence[Scene]) -> None:
    global _WORKER_JOBS
    _WORKER_JOBS = (rollout, scenes)


def _run_indexed(job: tuple[int, np.ndarray]) -> RolloutResult:
    if _WORKER_JOBS is None:
        raise RuntimeError("run_rollouts: a worker process started without its scenes")
    rollout, scenes = _WORKER_JOBS
    scene = scenes[job[0]]
    return rollout(scene, job[1], scene.settings)


def run_rollouts(
    jobs: Sequence[tuple[Scene, np.ndarray]], *, rollout: RolloutFunction = reference_rollout, processes: int = 1,
    progress: Callable[[int, int, float], None] | None = None,
) -> list[RolloutResult]:
    """Run one rollout per ``(scene, incision point (3,) base frame m)`` job, in order (the plan's and the studies'
    jobs alike), in this process or on ``processes`` worker processes; ``progress(done, total, elapsed_s)``."""
    started = time.perf_counter()
    total = len(jobs)
    results: list[RolloutResult] = []
    if processes <= 1:
        for scene, point in jobs:
            results.append(rollout(scene, point, scene.settings))
            if progress:
                progress(len(results), total, time.perf_counter() - started)
        return results
    scenes: list[Scene] = []
    positions: dict[int, int] = {}  # id(scene) -> its index in scenes (the jobs share scene objects)
    indexed = []
    for scene, point in jobs:
        if id(scene) not in positions:
            positions[id(scene)] = len(scenes)
            scenes.append(scene)
        indexed.append((positions[id(scene)], np.asarray(point, dtype=float)))
    with ProcessPoolExecutor(max_workers=processes, initializer=_init_worker, initargs=(rollout, scenes)) as pool:
        for result in pool.map(_run_indexed, indexed):
            results.append(result)
            if progress:
                progress(len(results), total, time.perf_counter() - started)
    return results


def plan_scene(
    scene: Scene, *, rollout: RolloutFunction = reference_rollout, processes: int = 1,
    progress: Callable[[int, int, float], None] | None = None,
) -> PlanResult:
    """Simulate every candidate of ``scene``, score and rank them.

    Parameters
    ----------
    scene : Scene
    rollout : the engine (default: the reference implementation).
    processes : how many worker processes (1 = in this process).
    progress : called as ``progress(done, total, elapsed_s)`` after each candidate.
    """
    started = time.perf_counter()
    total = len(scene.candidates)
    results = run_rollouts([(scene, scene.candidates.points[k]) for k in range(total)], rollout=rollout,
                           processes=processes, progress=progress)
    records = tuple(
        record_from_rollout(k, scene.candidates.indices[k], results[k], scene.weights) for k in range(total)
    )
    return PlanResult(
        candidates=records, optimal_id=rank(records), weights=scene.weights,
        settings=plan_settings(scene), wall_time_s=time.perf_counter() - started,
    )


def default_processes() -> int:
    """Worker processes for an offline plan: every core but keep at least one."""
    return max(1, len(os.sched_getaffinity(0)))


__all__ = [
    "CandidateRecord",
    "PlanResult",
    "default_processes",
    "plan_scene",
    "rank",
    "record_from_rollout",
    "rescore",
    "run_rollouts",
]
