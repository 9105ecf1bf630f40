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
from dataclasses import replace

import numpy as np

from .engines import RolloutFunction, reference_rollout
from .metrics import CostWeights, cost_terms
from .model import CandidateRecord, PlanRanking, RolloutResult, Scene
from .plan_document import plan_settings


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
        joint_velocity_margin_rad_s=result.joint_velocity_margin_rad_s, forbidden_region=result.forbidden_region,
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


def rescore(plan: PlanRanking, weights: CostWeights) -> PlanRanking:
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
) -> PlanRanking:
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
    return PlanRanking(
        candidates=records, optimal_id=rank(records), weights=scene.weights,
        settings=plan_settings(scene), wall_time_s=time.perf_counter() - started,
    )


def default_processes() -> int:
    """Worker processes for an offline plan: every core but keep at least one."""
    return max(1, len(os.sched_getaffinity(0)))


__all__ = [
    "CandidateRecord",
    "PlanRanking",
    "default_processes",
    "plan_scene",
    "rank",
    "record_from_rollout",
    "rescore",
    "run_rollouts",
]
