"""Core values <-> the project's messages (incision_msgs_py). Scene messages are in :mod:`.convert`."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from geometry_msgs.msg import Point
from incision_msgs_py.msg import (
    CandidateScore,
    GridSpec,
    PlanScene,
    RolloutJob,
)
from incision_msgs_py.msg import CostWeights as CostWeightsMsg
from incision_msgs_py.msg import RolloutResult as RolloutResultMsg

from ..core.metrics import CostWeights, StepSets
from ..core.rollout import Outcome, RolloutResult, RolloutScene, SimulationSettings
from ..core.scene import CandidateGrid, settings_from_json, settings_to_json
from ..core.search import CandidateRecord, record_from_rollout, record_to_json
from .convert import array_to_cloud, array_to_pose_array, cloud_to_array, pose_array_to_array


def point_msg(p: Sequence[float]) -> Point:
    return Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def point_array(msg: Point) -> np.ndarray:
    return np.array([msg.x, msg.y, msg.z], dtype=float)


def weights_to_msg(weights: CostWeights) -> CostWeightsMsg:
    return CostWeightsMsg(w_x=weights.w_x, w_tau=weights.w_tau, w_a=weights.w_a, w_delta=weights.w_delta)


def weights_from_msg(msg: CostWeightsMsg, field: str = "weights") -> CostWeights:
    """CostWeights from a message; a ValueError names the field (e.g. ``weights.w_x``) and the reason."""
    try:
        return CostWeights(w_x=msg.w_x, w_tau=msg.w_tau, w_a=msg.w_a, w_delta=msg.w_delta)
    except ValueError as error:
        raise ValueError(f"{field}: {error}") from error


def grid_from_msg(msg: GridSpec) -> CandidateGrid:
    """The request's grid; a ValueError names the field."""
    try:
        return CandidateGrid(
            origin=(msg.origin.x, msg.origin.y, msg.origin.z), axis_1=(msg.axis_1.x, msg.axis_1.y, msg.axis_1.z),
            axis_2=(msg.axis_2.x, msg.axis_2.y, msg.axis_2.z), step=msg.step, i_range=(msg.i_min, msg.i_max),
            j_range=(msg.j_min, msg.j_max),
        )
    except ValueError as error:
        raise ValueError(f"request.{error}") from error


def make_plan_scene(
    plan_id: str, frame_id: str, forbidden: np.ndarray, tumour_center: np.ndarray, tumour_radius: float,
    path_poses: np.ndarray, duration: float, settings: SimulationSettings, weights: CostWeights,
    override_weights: bool, candidate_count: int, stamp: Any = None,
) -> PlanScene:
    """The latched scene of one plan. Clouds go as float64 so the workers see exactly the planner's numbers."""
    msg = PlanScene()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.plan_id = plan_id
    msg.forbidden = array_to_cloud(forbidden, frame_id, stamp, dtype=np.float64)
    msg.tumour_center = point_msg(tumour_center)
    msg.tumour_radius = float(tumour_radius)
    msg.path = array_to_pose_array(path_poses, frame_id, stamp)
    msg.path_duration_s = float(duration)
    msg.candidate_count = int(candidate_count)
    msg.override_weights = bool(override_weights)
    msg.weights = weights_to_msg(weights)
    msg.settings_json = json.dumps(settings_to_json(settings, weights))
    return msg


def plan_scene_to_core(msg: PlanScene) -> tuple[RolloutScene, SimulationSettings]:
    """The rollout geometry and settings a worker needs from a PlanScene."""
    forbidden = cloud_to_array(msg.forbidden, "plan_scene.forbidden").points
    path = pose_array_to_array(msg.path, "plan_scene.path").poses
    settings, _ = settings_from_json(json.loads(msg.settings_json))
    scene = RolloutScene(
        forbidden=forbidden, tumour_center=point_array(msg.tumour_center), tumour_radius=msg.tumour_radius,
        path_poses=path, duration=msg.path_duration_s,
    )
    return scene, settings


def make_job(plan_id: str, job_id: int, worker: str, attempt: int, candidate_id: int, index: Sequence[int],
             point: np.ndarray) -> RolloutJob:
    job = RolloutJob(plan_id=plan_id, job_id=job_id, worker=worker, attempt=attempt, candidate_id=candidate_id)
    job.index = [int(index[0]), int(index[1])]
    job.point = point_msg(point)
    return job


def rollout_result_to_msg(job: RolloutJob, worker: str, result: RolloutResult) -> RolloutResultMsg:
    msg = RolloutResultMsg(plan_id=job.plan_id, job_id=job.job_id, worker=worker, candidate_id=job.candidate_id)
    msg.index = list(job.index)
    msg.point = job.point
    msg.reason = int(result.outcome)
    msg.reason_text = result.reason_text
    msg.steps_done = int(result.steps_done)
    msg.k_c = result.sets.k_c.tolist()
    msg.k_tau = result.sets.k_tau.tolist()
    msg.k_a = result.sets.k_a.tolist()
    msg.k_delta = result.sets.k_delta.tolist()
    msg.k_kappa = result.sets.k_kappa.tolist()
    msg.max_rcm_error_m = result.max_rcm_error_m
    msg.max_tip_error_m = result.max_tip_error_m
    msg.min_forbidden_distance_m = result.min_forbidden_distance_m
    msg.elapsed_s = result.elapsed_s
    return msg


def failed_result_msg(job: RolloutJob, worker: str, why: str) -> RolloutResultMsg:
    """What a worker sends when it could not run a job: not_evaluated, which the planner rejects and re-runs."""
    msg = RolloutResultMsg(plan_id=job.plan_id, job_id=job.job_id, worker=worker, candidate_id=job.candidate_id)
    msg.index = list(job.index)
    msg.point = job.point
    msg.reason = int(Outcome.NOT_EVALUATED)
    msg.reason_text = why[:1000]
    msg.max_rcm_error_m = msg.max_tip_error_m = msg.min_forbidden_distance_m = math.nan
    return msg


def result_problem(msg: RolloutResultMsg, expected_steps: int, expected_point: np.ndarray | None = None) -> str:
    """Why a worker's result cannot be used ("" if it can): a malformed result is rejected and re-run."""
    try:
        outcome = Outcome(msg.reason)
    except ValueError:
        return f"reason: unknown value {msg.reason}"
    if outcome is Outcome.NOT_EVALUATED:
        return "reason: a worker cannot report not_evaluated"
    arrays = {name: np.asarray(getattr(msg, name), dtype=float) for name in ("k_c", "k_tau", "k_a", "k_delta",
                                                                                "k_kappa")}
    for name, values in arrays.items():
        if len(values) != msg.steps_done:
            return f"{name}: {len(values)} values for steps_done = {msg.steps_done}"
        if not np.all(np.isfinite(values)) or np.any(values < 0):
            return f"{name}: non-finite or negative values"
    if outcome is Outcome.FEASIBLE:
        if msg.steps_done != expected_steps:
            return f"steps_done: {msg.steps_done} for a feasible rollout of {expected_steps} steps"
        if np.any(arrays["k_kappa"] < 1.0):
            return "k_kappa: isotropy values below 1"
    elif msg.steps_done > expected_steps:
        return f"steps_done: {msg.steps_done} > {expected_steps}"
    if expected_point is not None and not np.allclose(point_array(msg.point), expected_point, rtol=0, atol=1e-12):
        return "point: does not match the job's candidate"
    return ""


def record_from_result_msg(msg: RolloutResultMsg, weights: CostWeights) -> CandidateRecord:
    """Score a (validated) worker result into a core CandidateRecord."""
    sets = StepSets(
        k_c=np.asarray(msg.k_c, dtype=float), k_tau=np.asarray(msg.k_tau, dtype=float),
        k_a=np.asarray(msg.k_a, dtype=float), k_delta=np.asarray(msg.k_delta, dtype=float),
        k_kappa=np.asarray(msg.k_kappa, dtype=float),
    )
    rollout = RolloutResult(
        point=point_array(msg.point), outcome=Outcome(msg.reason), reason_text=msg.reason_text,
        steps_done=msg.steps_done, sets=sets, max_rcm_error_m=msg.max_rcm_error_m,
        max_tip_error_m=msg.max_tip_error_m, max_orientation_error_rad=math.nan,
        min_forbidden_distance_m=msg.min_forbidden_distance_m, q0=None, times=np.zeros(0),
        joint_positions=np.zeros((0, 0)), elapsed_s=msg.elapsed_s,
    )
    return record_from_rollout(msg.candidate_id, msg.index, rollout, weights)


def not_evaluated_record(candidate_id: int, index: Sequence[int], point: np.ndarray, why: str) -> CandidateRecord:
    empty = np.zeros(0)
    return CandidateRecord(
        candidate_id=candidate_id, index=(int(index[0]), int(index[1])), point=np.asarray(point, dtype=float),
        outcome=Outcome.NOT_EVALUATED, reason_text=why, cost=None,
        sets=StepSets(k_c=empty, k_tau=empty, k_a=empty, k_delta=empty, k_kappa=empty),
        max_rcm_error_m=math.nan, max_tip_error_m=math.nan, min_forbidden_distance_m=math.nan, steps_done=0,
        elapsed_s=0.0,
    )


def record_to_score(record: CandidateRecord) -> CandidateScore:
    cost = record.cost
    nan = math.nan
    score = CandidateScore(
        candidate_id=record.candidate_id, feasible=record.feasible, reason=int(record.outcome),
        reason_text=record.reason_text or record.outcome.label,
        f=cost.f if cost else nan, f_f=cost.f_f if cost else nan, f_delta=cost.f_delta if cost else nan,
        f_kappa=cost.f_kappa if cost else nan, kappa_max=cost.kappa_max if cost else nan,
        kappa_mean=cost.kappa_mean if cost else nan, max_rcm_error_m=record.max_rcm_error_m,
        max_tip_error_m=record.max_tip_error_m,
    )
    score.index = [int(record.index[0]), int(record.index[1])]
    score.point = point_msg(record.point)
    return score


def _number(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def score_to_json(score: CandidateScore) -> dict[str, Any]:
    """A CandidateScore in the plan.json schema (the same keys as :func:`core.search.record_to_json`)."""
    outcome = Outcome(score.reason)
    row = {
        "candidate_id": int(score.candidate_id),
        "index": [int(score.index[0]), int(score.index[1])],
        "point": [score.point.x, score.point.y, score.point.z],
        "feasible": bool(score.feasible),
        "reason": outcome.label,
        "reason_text": "" if score.reason_text == outcome.label else score.reason_text,
        "F": _number(score.f),
        "F_f": _number(score.f_f),
        "F_delta": _number(score.f_delta),
        "F_kappa": _number(score.f_kappa),
        "kappa_max": _number(score.kappa_max),
        "kappa_mean": _number(score.kappa_mean),
        "max_rcm_error_m": _number(score.max_rcm_error_m),
        "max_tip_error_m": _number(score.max_tip_error_m),
    }
    return row


def plan_json_from_scores(
    scores: Sequence[CandidateScore], optimal_id: int | None, settings: dict[str, Any], wall_time_s: float,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """plan.json (same schema as the offline plan) from the service's CandidateScore list."""
    rows = [score_to_json(s) for s in scores]
    optimal = None
    if optimal_id is not None and 0 <= optimal_id < len(rows) and rows[optimal_id]["feasible"]:
        best = rows[optimal_id]
        optimal = {k: best[k] for k in ("candidate_id", "index", "point", "F", "F_f", "F_delta", "F_kappa")}
    excluded: dict[str, int] = {}
    for row in rows:
        if not row["feasible"]:
            excluded[row["reason"]] = excluded.get(row["reason"], 0) + 1
    plan = {"optimal": optimal, "candidates": rows, "excluded": excluded, "settings": settings,
            "wall_time_s": wall_time_s}
    if extra:
        plan.update(extra)
    return plan


__all__ = [
    "failed_result_msg",
    "grid_from_msg",
    "make_job",
    "make_plan_scene",
    "not_evaluated_record",
    "plan_json_from_scores",
    "plan_scene_to_core",
    "point_array",
    "point_msg",
    "record_from_result_msg",
    "record_to_json",
    "record_to_score",
    "result_problem",
    "rollout_result_to_msg",
    "score_to_json",
    "weights_from_msg",
    "weights_to_msg",
]
