"""Core values <-> the project's messages (incision_msgs_py). Scene messages are in :mod:`.convert`."""

from __future__ import annotations

import array
import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

import numpy as np
from geometry_msgs.msg import Point, Vector3
from incision_msgs_py.msg import BasePose as BasePoseMsg
from incision_msgs_py.msg import (
    BaseScore,
    CandidateScore,
    GridSpec,
    PlanScene,
    PlanScores,
    RobustScore,
    RolloutJob,
    WeightInterval,
)
from incision_msgs_py.msg import CostWeights as CostWeightsMsg
from incision_msgs_py.msg import RolloutResult as RolloutResultMsg
from incision_msgs_py.msg import SimulationSettings as SimulationSettingsMsg

from ..core.metrics import CostTerms, CostWeights, StepSets, metric_table, set_names, term_names
from ..core.model import CandidateGrid, CandidateRecord, Candidates, Outcome, RolloutResult, Scene, SimulationSettings
from ..core.plan_document import plan_document
from ..core.search import record_from_rollout
from ..core.studies.bases import BasePose
from ..core.studies.uncertainty import Perturbation, PerturbationModel
from ..core.studies.weights import check_factor_range
from ..core.validation import check_body_mesh
from ..planning.intake import IntakeRules, PlanRequest, check_candidates, checked_request, grid_candidates
from ..planning.session import Ranking
from ..planning.study_driver import StudyJob, StudySpec
from .convert import array_to_cloud, array_to_pose_array, cloud_to_array, msgs_to_points, pose_array_to_array
from .convert.clouds import REGION_FIELD


def point_msg(p: Sequence[float]) -> Point:
    return Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def point_array(msg: Point) -> np.ndarray:
    return np.array([msg.x, msg.y, msg.z], dtype=float)


_LEGACY_WEIGHTS = ("w_x", "w_tau", "w_a", "w_delta")  # CostWeights.msg's fixed fields: the paper's weights


def weights_to_msg(weights: CostWeights) -> CostWeightsMsg:
    """Every weight by name, and the paper's four in their fixed fields too."""
    msg = CostWeightsMsg(names=list(weights), values=[float(v) for v in weights.values()])
    for name in _LEGACY_WEIGHTS:
        setattr(msg, name, weights[name])
    return msg


def weights_from_msg(msg: CostWeightsMsg, field: str = "weights") -> CostWeights:
    """CostWeights from a message; a ValueError names the field (e.g. ``weights.w_x``) and the reason.

    With ``names`` empty the paper's fixed fields give the weights (any other weight keeps its default); with
    ``names`` given, the named values do, and every weight not named keeps its default.
    """
    try:
        if not len(msg.names):
            return CostWeights(**{name: getattr(msg, name) for name in _LEGACY_WEIGHTS})
        if len(msg.names) != len(msg.values):
            raise ValueError(f"{len(msg.names)} names for {len(msg.values)} values")
        return CostWeights(**dict(zip(msg.names, msg.values, strict=True)))
    except ValueError as error:
        raise ValueError(f"{field}: {error}") from error


# ------------------------------------------------------------------------------------------- settings
_ValueT = TypeVar("_ValueT")


def _to_msg(value: Any, msg: Any) -> Any:
    """Fill ``msg`` from the dataclass ``value`` field by field (the message mirrors the dataclass)."""
    for field in dataclasses.fields(value):
        item = getattr(value, field.name)
        if dataclasses.is_dataclass(item):
            _to_msg(item, getattr(msg, field.name))
        else:
            setattr(msg, field.name, list(item) if isinstance(item, tuple) else item)
    return msg


def _from_msg(cls: type[_ValueT], msg: Any) -> _ValueT:
    """The dataclass ``cls`` from its mirror message (sequences become tuples, as the dataclasses hold them).

    A field the message does not have (one recorded before the field was appended) keeps the default."""
    values: dict[str, Any] = {}
    for field in dataclasses.fields(cls):  # type: ignore[arg-type]
        if not hasattr(msg, field.name):
            continue
        item = getattr(msg, field.name)
        default = getattr(cls(), field.name)
        if dataclasses.is_dataclass(default):
            values[field.name] = _from_msg(type(default), item)
        elif isinstance(default, tuple):
            values[field.name] = tuple(item.tolist() if hasattr(item, "tolist") else item)
        else:
            values[field.name] = type(default)(item)
    return cls(**values)


def settings_to_msg(settings: SimulationSettings) -> SimulationSettingsMsg:
    return _to_msg(settings, SimulationSettingsMsg())


def settings_from_msg(msg: SimulationSettingsMsg, field: str = "settings") -> SimulationSettings:
    """The settings of a plan scene; a ValueError names the field."""
    try:
        return _from_msg(SimulationSettings, msg)
    except (TypeError, ValueError) as error:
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
    override_weights: bool, candidate_count: int, stamp: Any = None, regions: np.ndarray | None = None,
    region_names: Sequence[str] = (),
) -> PlanScene:
    """The latched scene of one plan. Clouds go as float64 so the workers see exactly the planner's numbers;
    ``regions`` (M,) the forbidden points' region indices (the cloud's ``region`` field; None or empty: none),
    ``region_names`` their names."""
    msg = PlanScene()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.plan_id = plan_id
    msg.forbidden = array_to_cloud(forbidden, frame_id, stamp, dtype=np.float64,
                                   extra_fields=region_field(forbidden, regions))
    msg.forbidden_region_names = list(region_names)
    msg.tumour_center = point_msg(tumour_center)
    msg.tumour_radius = float(tumour_radius)
    msg.path = array_to_pose_array(path_poses, frame_id, stamp)
    msg.path_duration_s = float(duration)
    msg.candidate_count = int(candidate_count)
    msg.override_weights = bool(override_weights)
    msg.weights = weights_to_msg(weights)
    msg.settings = settings_to_msg(settings)
    return msg


def region_field(points: np.ndarray, regions: np.ndarray | None) -> dict[str, np.ndarray] | None:
    """The ``region`` field (uint32 per point) of a forbidden cloud of ``points`` (M, 3), or None without regions."""
    if regions is None or not len(regions) or not len(points):
        return None
    return {REGION_FIELD: np.asarray(regions, dtype=np.uint32)}


def plan_scene_to_core(msg: PlanScene, forbidden: np.ndarray | None = None,
                       regions: np.ndarray | None = None) -> tuple[Scene, SimulationSettings]:
    """The plan's scene (with its settings, and its candidates when the message lists them) from a PlanScene,
    and the settings alone, as a worker uses them. ``forbidden`` (M, 3) m and ``regions`` (M,) or (0,): the cloud
    of the plan scene that ``msg.forbidden_from`` names, for a message that carries none."""
    if forbidden is None:
        if getattr(msg, "forbidden_from", ""):
            raise ValueError(f"plan_scene.forbidden_from: the cloud is that of plan {msg.forbidden_from!r}, "
                             "which was not received")
        cloud = cloud_to_array(msg.forbidden, "plan_scene.forbidden")
        forbidden, regions = cloud.points, cloud.regions
    path = pose_array_to_array(msg.path, "plan_scene.path").poses
    settings = settings_from_msg(msg.settings, "plan_scene.settings")
    vertices = np.asarray(getattr(msg, "body_vertices", ()), dtype=float)  # absent from older bags: no body
    faces = np.asarray(getattr(msg, "body_faces", ()), dtype=np.int64)
    if len(vertices) % 3 or len(faces) % 3:
        raise ValueError(f"plan_scene.body_mesh: {len(vertices)} vertex and {len(faces)} face values, "
                         "expected multiples of 3")
    check_body_mesh(vertices.reshape(-1, 3), faces.reshape(-1, 3), "plan_scene.body_mesh")
    scene = Scene(
        name=msg.plan_id, frame_id=msg.header.frame_id, forbidden=forbidden,
        tumour_center=point_array(msg.tumour_center), tumour_radius=msg.tumour_radius, path_poses=path,
        duration=msg.path_duration_s, settings=settings, body_vertices=vertices.reshape(-1, 3),
        body_faces=faces.reshape(-1, 3), region_names=tuple(getattr(msg, "forbidden_region_names", ())),
        forbidden_regions=np.zeros(0, dtype=np.int64) if regions is None else np.asarray(regions, dtype=np.int64),
    )
    if len(msg.candidates):
        scene = scene.with_candidates(Candidates.from_points([point_array(p) for p in msg.candidates]))
    return scene, settings


def make_job(plan_id: str, job_id: int, worker: str, attempt: int, candidate_id: int, index: Sequence[int],
             point: np.ndarray) -> RolloutJob:
    job = RolloutJob(plan_id=plan_id, job_id=job_id, worker=worker, attempt=attempt, candidate_id=candidate_id)
    job.index = [int(index[0]), int(index[1])]
    job.point = point_msg(point)
    return job


_PERTURBATION_FIELDS = ("rotation_vector", "translation", "centre", "forbidden_shift", "tumour_shift")


def set_job_perturbation(job: RolloutJob, draw: int, perturbation: Perturbation) -> RolloutJob:
    """Mark ``job`` as draw ``draw`` of an uncertainty study, run with the anatomy moved by ``perturbation``."""
    job.perturbed = True
    job.draw = int(draw)
    for name in _PERTURBATION_FIELDS:
        x, y, z = getattr(perturbation, name)
        setattr(job, name, Point(x=x, y=y, z=z) if name == "centre" else Vector3(x=x, y=y, z=z))
    return job


def job_perturbation(job: RolloutJob) -> Perturbation | None:
    """The anatomy's displacement a job asks for (None for an ordinary job); ValueError names a bad field."""
    if not job.perturbed:
        return None
    values = {name: (getattr(job, name).x, getattr(job, name).y, getattr(job, name).z)
              for name in _PERTURBATION_FIELDS}
    return Perturbation(**values)


def set_job_base(job: RolloutJob, base: BasePose) -> RolloutJob:
    """Mark ``job`` as a base-placement job: the robot stands at ``base`` (its point is in that base's frame)."""
    job.at_base = True
    job.base_origin = point_msg(base.origin)
    job.base_yaw = float(base.yaw)
    return job


def set_study_job(job: RolloutJob, spec: StudyJob | None) -> bool:
    """Fill a study job's draw (its anatomy displacement) or robot base into its message; False when there is no
    job to fill (``spec`` None: its study is over)."""
    if spec is None:
        return False
    if spec.perturbation is not None:
        set_job_perturbation(job, spec.draw, spec.perturbation)
    if spec.base is not None:
        set_job_base(job, spec.base)
    job.dt_divisor = int(spec.dt_divisor)
    return True


def job_dt_divisor(job: RolloutJob) -> int:
    """1 for a job at the plan scene's dt, 2 for the convergence check's dt/2 (0 and absent fields, as in jobs
    recorded before the check, mean 1); ValueError for another divisor."""
    divisor = int(getattr(job, "dt_divisor", 0)) or 1
    if divisor not in (1, 2):
        raise ValueError(f"job.dt_divisor: must be 0, 1 or 2, got {divisor}")
    return divisor


def job_base(job: RolloutJob) -> BasePose | None:
    """The robot base a job asks for (None: the plan's own); ValueError names a bad field."""
    if not getattr(job, "at_base", False):  # absent from jobs recorded before the base study
        return None
    return BasePose(origin=(job.base_origin.x, job.base_origin.y, job.base_origin.z), yaw=job.base_yaw)


def base_pose_to_msg(base: BasePose) -> BasePoseMsg:
    """A base of the base-placement study as a message (origin m, yaw rad)."""
    return BasePoseMsg(origin=point_msg(base.origin), yaw=float(base.yaw))


def base_pose_from_msg(msg: BasePoseMsg, field: str = "base") -> BasePose:
    """A BasePose message as core's; a ValueError names the field (e.g. ``request.bases[2]``)."""
    try:
        return BasePose(origin=(msg.origin.x, msg.origin.y, msg.origin.z), yaw=msg.yaw)
    except ValueError as error:
        raise ValueError(f"{field}: {error}") from error


# request field -> the name core's study errors give it
_STUDY_FIELDS = {"uncertainty.draws": "request.uncertainty_draws",
                 "uncertainty.rot_sigma_rad": "request.reg_rot_sigma_rad",
                 "uncertainty.trans_sigma_m": "request.reg_trans_sigma_m",
                 "uncertainty.centre": "request.reg_centre",
                 "uncertainty.forbidden_shift_sigma_m": "request.forbidden_shift_sigma_m",
                 "uncertainty.tumour_shift_sigma_m": "request.tumour_shift_sigma_m",
                 "weight_sensitivity.factor_range": "request.weight_factor_low/high"}


def study_from_request(request: Any) -> StudySpec:
    """The studies a PlanIncision request asks for (all off by default); ValueError naming the request field.

    Sigmas in rad and m, bases in m and rad. A zero factor of ``weight_factor_low`` / ``weight_factor_high`` is
    the CLI's default (0.1, 10).
    """
    try:
        model = None
        if request.uncertainty_draws:
            c = request.reg_centre
            model = PerturbationModel(
                draws=int(request.uncertainty_draws), rot_sigma_rad=request.reg_rot_sigma_rad,
                trans_sigma_m=request.reg_trans_sigma_m,
                centre=(c.x, c.y, c.z) if request.reg_centre_given else None,
                forbidden_shift_sigma_m=request.forbidden_shift_sigma_m,
                tumour_shift_sigma_m=request.tumour_shift_sigma_m, seed=int(request.study_seed))
        factors = None
        if request.weight_sensitivity:
            factors = check_factor_range((request.weight_factor_low or 0.1, request.weight_factor_high or 10.0))
        bases = tuple(base_pose_from_msg(b, f"request.bases[{i}]") for i, b in enumerate(request.bases))
    except ValueError as error:
        text = str(error)
        for core_name, field in _STUDY_FIELDS.items():
            text = text.replace(core_name, field)
        raise ValueError(text) from error
    return StudySpec(model=model, limit=int(request.study_candidates), factor_range=factors, bases=bases,
                     convergence=int(getattr(request, "check_convergence", 0)))


def own_candidates(request: Any) -> bool:
    """Whether a PlanIncision request brings its candidates (a list or a grid); else the plan takes the scene's."""
    return len(request.candidates) > 0 or bool(request.use_grid)


def request_from_msg(request: Any, scene_candidates: Candidates, rules: IntakeRules) -> PlanRequest:
    """A PlanIncision request (the service's, or the action's goal) as its checked value: the one conversion,
    whose checks are :mod:`..planning.intake`'s. ``scene_candidates``: the plan's unless the request brings its
    own. Raises SceneInputError / ValueError naming the request field, the first that fails in field order."""
    candidates = scene_candidates
    if len(request.candidates):
        check_candidates("request.candidates", len(request.candidates), rules.bounds)  # counted before converted
        candidates = Candidates.from_points(msgs_to_points(request.candidates, "request.candidates"))
    elif request.use_grid:
        candidates = grid_candidates(grid_from_msg(request.grid), rules.bounds)
    weights = weights_from_msg(request.weights, "request.weights") if request.override_weights else None
    return checked_request(rules, candidates, weights, study_from_request(request), bool(request.record),
                           request.bag_dir)


def _result_for(job: RolloutJob, worker: str) -> RolloutResultMsg:
    """A result addressed like its job (plan, job, candidate, index, point), from ``worker``."""
    msg = RolloutResultMsg(plan_id=job.plan_id, job_id=job.job_id, worker=worker, candidate_id=job.candidate_id,
                           session_id=job.session_id)
    msg.index = list(job.index)
    msg.point = job.point
    return msg


def rollout_result_to_msg(job: RolloutJob, worker: str, result: RolloutResult) -> RolloutResultMsg:
    msg = _result_for(job, worker)
    msg.reason = int(result.outcome)
    msg.reason_text = result.reason_text
    msg.steps_done = int(result.steps_done)
    set_sets(msg, dict(result.sets.items()))
    msg.max_rcm_error_m = result.max_rcm_error_m
    msg.max_tip_error_m = result.max_tip_error_m
    msg.min_forbidden_distance_m = result.min_forbidden_distance_m
    msg.elapsed_s = result.elapsed_s
    msg.joint_limit_margin_rad = result.joint_limit_margin_rad
    msg.joint_velocity_margin_rad_s = result.joint_velocity_margin_rad_s
    msg.forbidden_region = result.forbidden_region
    return msg


def failed_result_msg(job: RolloutJob, worker: str, why: str) -> RolloutResultMsg:
    """What a worker sends when it could not run a job: not_evaluated, which the planner rejects and re-runs."""
    msg = _result_for(job, worker)
    msg.reason = int(Outcome.NOT_EVALUATED)
    msg.reason_text = why[:1000]
    msg.max_rcm_error_m = msg.max_tip_error_m = msg.min_forbidden_distance_m = math.nan
    msg.joint_limit_margin_rad = msg.joint_velocity_margin_rad_s = math.nan
    return msg


def set_sets(msg: RolloutResultMsg, sets: Mapping[str, Sequence[float] | np.ndarray]) -> None:
    """Put per-step sets into a result: names in order, values set after set (each of steps_done values)."""
    msg.set_names = list(sets)
    # array('d'): rclpy takes it as it is, a list it checks element by element (25k values: 6 ms against 0.1 ms)
    values = np.concatenate([np.asarray(v, dtype=float) for v in sets.values()]) if sets else np.zeros(0)
    msg.set_values = array.array("d", values.tobytes())


def sets_of(msg: RolloutResultMsg) -> dict[str, np.ndarray]:
    """The per-step sets of a result by name; a ValueError when the values do not split into them."""
    values = np.asarray(msg.set_values, dtype=float)
    names = list(msg.set_names)
    if len(set(names)) != len(names):
        raise ValueError(f"set_names: repeated names {names}")
    if len(values) != len(names) * msg.steps_done:
        raise ValueError(f"set_values: {len(values)} values for {len(names)} sets x steps_done = {msg.steps_done}")
    return dict(zip(names, values.reshape(len(names), msg.steps_done), strict=True))


def result_problem(msg: RolloutResultMsg, expected_steps: int, expected_point: np.ndarray | None = None) -> str:
    """Why a worker's result cannot be used ("" if it can): a malformed result is rejected and re-run."""
    try:
        outcome = Outcome(msg.reason)
    except ValueError:
        return f"reason: unknown value {msg.reason}"
    if outcome is Outcome.NOT_EVALUATED:
        return "reason: a worker cannot report not_evaluated"
    if sorted(msg.set_names) != sorted(set_names()):
        return f"set_names: {list(msg.set_names)}, expected the metric table's {list(set_names())}"
    try:
        arrays = sets_of(msg)
    except ValueError as error:
        return str(error)
    for name, values in arrays.items():
        if not np.all(np.isfinite(values)) or np.any(values < 0):
            return f"{name}: non-finite or negative values"
    if outcome is Outcome.FEASIBLE:
        if msg.steps_done != expected_steps:
            return f"steps_done: {msg.steps_done} for a feasible rollout of {expected_steps} steps"
        for metric in metric_table():
            if np.any(arrays[metric.set_name] < metric.minimum):
                return f"{metric.set_name}: values below {metric.minimum:g} ({metric.label})"
    elif msg.steps_done > expected_steps:
        return f"steps_done: {msg.steps_done} > {expected_steps}"
    if expected_point is not None and not np.allclose(point_array(msg.point), expected_point, rtol=0, atol=1e-12):
        return "point: does not match the job's candidate"
    return ""


def result_check(msg: RolloutResultMsg, steps: int, point: np.ndarray) -> str:
    """Why the planner rejects a worker's result ("" if it does not), with the worker's reason if it gave one."""
    problem = result_problem(msg, steps, point)
    if problem and msg.reason == Outcome.NOT_EVALUATED and msg.reason_text:  # the worker says why it failed
        problem = f"{problem}: {msg.reason_text}"
    return problem


def scores_ranking(msg: PlanScores) -> Ranking:
    """What the plan session needs of the scorer's ranking."""
    return Ranking(complete=msg.complete, scored=frozenset(s.candidate_id for s in msg.candidates),
                   optimal_candidate_id=msg.optimal_candidate_id)


def ranked_with(msg: PlanScores) -> tuple[CostWeights, int]:
    """The weights a ranking was scored with and its optimum's candidate id (-1: none feasible)."""
    return weights_from_msg(msg.weights, "scores.weights"), msg.optimal_candidate_id


def record_from_result_msg(msg: RolloutResultMsg, weights: CostWeights) -> CandidateRecord:
    """Score a (validated) worker result into a core CandidateRecord."""
    return record_from_rollout(msg.candidate_id, msg.index, rollout_from_result_msg(msg), weights)


def rollout_from_result_msg(msg: RolloutResultMsg) -> RolloutResult:
    """A (validated) worker result as core's RolloutResult (no trajectory: results carry none)."""
    sets = StepSets(**sets_of(msg))
    return RolloutResult(
        point=point_array(msg.point), outcome=Outcome(msg.reason), reason_text=msg.reason_text,
        steps_done=msg.steps_done, sets=sets, max_rcm_error_m=msg.max_rcm_error_m,
        max_tip_error_m=msg.max_tip_error_m, max_orientation_error_rad=math.nan,
        min_forbidden_distance_m=msg.min_forbidden_distance_m, q0=None, times=np.zeros(0),
        joint_positions=np.zeros((0, 0)), elapsed_s=msg.elapsed_s,
        # absent from results recorded before the arm checks
        joint_limit_margin_rad=getattr(msg, "joint_limit_margin_rad", math.nan),
        joint_velocity_margin_rad_s=getattr(msg, "joint_velocity_margin_rad_s", math.nan),
        forbidden_region=getattr(msg, "forbidden_region", ""),  # absent from results recorded before regions
    )


def record_to_score(record: CandidateRecord) -> CandidateScore:
    """A scored candidate as a message: the paper's terms in their fields, every term by name."""
    cost = record.cost
    nan = math.nan
    terms = cost.terms if cost else {}
    score = CandidateScore(
        candidate_id=record.candidate_id, feasible=record.feasible, reason=int(record.outcome),
        reason_text=record.reason_text or record.outcome.label,
        f=cost.f if cost else nan, f_f=terms.get("F_f", nan), f_delta=terms.get("F_delta", nan),
        f_kappa=terms.get("F_kappa", nan), kappa_max=cost.kappa_max if cost else nan,
        kappa_mean=cost.kappa_mean if cost else nan, max_rcm_error_m=record.max_rcm_error_m,
        max_tip_error_m=record.max_tip_error_m, min_forbidden_distance_m=record.min_forbidden_distance_m,
        steps_done=int(record.steps_done), joint_limit_margin_rad=record.joint_limit_margin_rad,
        joint_velocity_margin_rad_s=record.joint_velocity_margin_rad_s, forbidden_region=record.forbidden_region,
    )
    score.term_names = list(term_names())
    score.term_values = [float(terms.get(t, nan)) for t in term_names()]
    score.index = [int(record.index[0]), int(record.index[1])]
    score.point = point_msg(record.point)
    return score


def score_to_record(score: CandidateScore) -> CandidateRecord:
    """A CandidateScore back as a core record (without its per-step sets), e.g. to write plan.json."""
    outcome = Outcome(score.reason)
    cost = None
    if score.feasible:
        cost = CostTerms(f=score.f, terms=dict(zip(score.term_names, score.term_values, strict=True)),
                         kappa_max=score.kappa_max, kappa_mean=score.kappa_mean)
    return CandidateRecord(
        candidate_id=int(score.candidate_id), index=(int(score.index[0]), int(score.index[1])),
        point=point_array(score.point), outcome=outcome,
        reason_text="" if score.reason_text == outcome.label else score.reason_text, cost=cost,
        sets=StepSets.empty(), max_rcm_error_m=score.max_rcm_error_m, max_tip_error_m=score.max_tip_error_m,
        min_forbidden_distance_m=score.min_forbidden_distance_m, steps_done=int(score.steps_done), elapsed_s=0.0,
        joint_limit_margin_rad=getattr(score, "joint_limit_margin_rad", math.nan),  # absent from older bags
        joint_velocity_margin_rad_s=getattr(score, "joint_velocity_margin_rad_s", math.nan),
        forbidden_region=getattr(score, "forbidden_region", ""),
    )


def _number(value: Any) -> float:
    """A plan.json number (null: NaN) as a message's float."""
    return math.nan if value is None else float(value)


def _id(value: Any) -> int:
    """A plan.json candidate id (null: -1) as a message's int32."""
    return -1 if value is None else int(value)


def set_typed_studies(result: Any, studies: Mapping[str, Any]) -> None:
    """The typed study fields of a PlanResult (or response) from the plan.json study sections ``studies``
    (``uncertainty``, ``weight_sensitivity``, ``bases``: core's ``to_json``), so the two say the same.
    A study not in ``studies`` leaves its fields empty (-1 for the best base)."""
    uncertainty = studies.get("uncertainty")
    result.robust_scores = [
        RobustScore(candidate_id=int(c["candidate_id"]), draws=int(c["draws"]), p_feasible=_number(c["p_feasible"]),
                    f_mean=_number(c["F_mean"]), f_p90=_number(c["F_p90"]), f_worst=_number(c["F_worst"]),
                    worst_min_distance_m=_number(c["worst_min_distance_m"]), f_nominal=_number(c["F_nominal"]))
        for c in (uncertainty or {}).get("candidates", ())]
    result.weight_intervals = [
        WeightInterval(weight=i["weight"], value=float(i["value"]), factor_range_low=float(i["factor_range"][0]),
                       factor_range_high=float(i["factor_range"][1]), low_factor=float(i["low_factor"]),
                       high_factor=float(i["high_factor"]), low_runner_up=_id(i["low_runner_up"]),
                       high_runner_up=_id(i["high_runner_up"]))
        for i in studies.get("weight_sensitivity") or ()]
    bases = studies.get("bases") or {}
    result.base_scores = [
        BaseScore(base=base_pose_to_msg(BasePose(origin=tuple(row["base"]["origin"]), yaw=row["base"]["yaw"])),
                  unreachable=bool(row["unreachable"]), optimal_candidate_id=_id(row["optimal_candidate_id"]),
                  f=[_number(f) for f in row["F"]], reason=list(row["reason"]))
        for row in bases.get("bases", ())]
    best = bases.get("best")
    result.best_base_index = _id(best["base_index"]) if best else -1
    result.best_base_candidate_id = _id(best["candidate_id"]) if best else -1
    convergence = studies.get("convergence")
    result.convergence_holds = -1 if convergence is None else int(bool(convergence["holds"]))
    result.convergence_max_relative_f_change = (math.nan if convergence is None else
                                                _number(convergence["max_relative_f_change"]))


def plan_json_from_scores(
    scores: Sequence[CandidateScore], optimal_id: int | None, settings: dict[str, Any], wall_time_s: float,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """plan.json (:func:`core.plan_document.plan_document`) from the service's CandidateScore list."""
    records = [score_to_record(s) for s in scores]
    position = next((k for k, r in enumerate(records) if r.candidate_id == optimal_id), None)
    return plan_document(records, position, settings, wall_time_s, **(extra or {}))


__all__ = [
    "base_pose_from_msg",
    "base_pose_to_msg",
    "failed_result_msg",
    "grid_from_msg",
    "make_job",
    "make_plan_scene",
    "plan_json_from_scores",
    "plan_scene_to_core",
    "point_array",
    "point_msg",
    "record_from_result_msg",
    "record_to_score",
    "region_field",
    "result_problem",
    "rollout_result_to_msg",
    "score_to_record",
    "set_sets",
    "set_typed_studies",
    "sets_of",
    "settings_from_msg",
    "settings_to_msg",
    "weights_from_msg",
    "weights_to_msg",
]
