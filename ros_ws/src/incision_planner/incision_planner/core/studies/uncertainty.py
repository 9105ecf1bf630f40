"""Studies of a plan a surgeon can trust: registration error and organ shift, the weights, the robot's base.

Three studies, all ROS-free, all built from ordinary rollouts (``search.run_rollouts`` offline; a simulator
worker runs a draw or a base that a RolloutJob carries: the planner hands them out, planning/studies.py) or from
stored sets (no rollout at all):

* **Uncertainty** (:class:`PerturbationModel`, :func:`apply_perturbation`, :func:`summarize_uncertainty`).
  The model: the robot executes what was planned *in its base frame* -- the incision point and the tool-tip
  path stay where they are in the base frame -- while the patient's anatomy (forbidden clouds, tumour) is where
  registration error and organ shift put it. A draw is a rigid registration error (a rotation vector drawn
  with sigma ``rot_sigma_deg`` per axis, about ``centre``, then a translation with sigma ``trans_sigma_mm``
  per axis) applied to the whole anatomy, plus an optional per-region shift of the forbidden cloud and of the
  tumour. Why this model: it is what happens in the room (the robot follows the plan's numbers, the anatomy
  is not where the images said), and since the tool's motion depends only on the path and the incision
  (the repulsion of eqs 18-21 is a metric, not a force the controller applies), a candidate's minimum
  distance to the forbidden region changes by exactly the anatomy's displacement: a translation by ``s``
  along the closest-approach direction makes a candidate at ``m`` from the forbidden region infeasible exactly
  when ``s > m - d_c``. The same N draws are used for every candidate (common random numbers, so candidates
  are compared on the same scenes).
* **Weight sensitivity** (:func:`weight_sensitivity`): F is affine in ``1/w`` (DIVIDE) or ``1/w^2`` (SCALE) of
  each weight, so the factor at which another candidate overtakes the optimum is solved in closed form.
* **Base placement** (:class:`BasePose`, :func:`scene_in_base`, :func:`summarize_bases`): a base pose is a
  rigid transform of the whole scene into the robot base frame; every (base, candidate) pair is a rollout.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..linalg import matrix_to_quat, quat_to_matrix
from ..metrics import CostWeights, Weighting, cost_terms, weight_contributions
from ..model import CandidateRecord, Candidates, Outcome, PlanRanking, RolloutResult, Scene
from ..search import record_from_rollout

__all__ = [
    "ROBUST_MIN_PROBABILITY",
    "ROBUST_RULE",
    "BasePose",
    "BaseStudy",
    "CandidateRobustness",
    "DrawResult",
    "Perturbation",
    "PerturbationModel",
    "UncertaintyStudy",
    "WeightInterval",
    "apply_perturbation",
    "base_grid",
    "base_jobs",
    "bases_from_rollouts",
    "check_factor_range",
    "contenders",
    "draw_result",
    "rotation_matrix",
    "run_bases",
    "run_uncertainty",
    "scene_in_base",
    "summarize_bases",
    "summarize_uncertainty",
    "uncertainty_from_rollouts",
    "uncertainty_jobs",
    "weight_sensitivity",
]

# The robust optimum must stay feasible in at least this share of the draws (31 of 32).
ROBUST_MIN_PROBABILITY = 0.95


def rotation_matrix(rotation_vector: Sequence[float]) -> np.ndarray:
    """(3, 3) rotation of a rotation vector (axis * angle, rad), by Rodrigues; exactly the identity for 0."""
    v = np.asarray(rotation_vector, dtype=float).reshape(3)
    theta = float(np.linalg.norm(v))
    if theta == 0.0:
        return np.eye(3)
    k = v / theta
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * K + (1.0 - math.cos(theta)) * (K @ K)


def _vec3(value: ArrayLike, what: str) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what}: expected 3 finite numbers, got {list(arr)}")
    return float(arr[0]), float(arr[1]), float(arr[2])


def _finite(value: float) -> float | None:
    """JSON has no NaN: a value that is not finite is written as null (as core.plan_document does)."""
    return float(value) if math.isfinite(value) else None


# ---------------------------------------------------------------------------------------------- uncertainty
@dataclass(frozen=True)
class Perturbation:
    """One draw of the anatomy's displacement; the robot, the path and the candidates do not move.

    A point ``p`` (base frame, m) of the anatomy goes to ``R (p - c) + c + t`` (``R`` of ``rotation_vector``,
    rad, about ``centre`` c, m; ``translation`` t, m), then the forbidden cloud moves by ``forbidden_shift``
    and the tumour (centre and cloud) by ``tumour_shift`` (m). The body mesh and the kidney cloud (display only)
    follow the registration error.
    """

    rotation_vector: tuple[float, float, float] = (0.0, 0.0, 0.0)
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    centre: tuple[float, float, float] = (0.0, 0.0, 0.0)
    forbidden_shift: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tumour_shift: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("rotation_vector", "translation", "centre", "forbidden_shift", "tumour_shift"):
            object.__setattr__(self, name, _vec3(getattr(self, name), f"perturbation.{name}"))

    def rigid(self) -> tuple[np.ndarray, np.ndarray]:
        """``(R (3, 3), offset (3,))`` with the registration error ``p -> R p + offset``. The offset is
        ``c - R c + t``, exactly 0 for the identity, so a zero perturbation leaves every coordinate unchanged."""
        R = rotation_matrix(self.rotation_vector)
        c = np.asarray(self.centre)
        return R, c - R @ c + np.asarray(self.translation)

    def to_json(self) -> dict[str, list[float]]:
        return {name: list(getattr(self, name)) for name in
                ("rotation_vector", "translation", "centre", "forbidden_shift", "tumour_shift")}


def apply_perturbation(scene: Scene, perturbation: Perturbation) -> Scene:
    """``scene`` as the robot meets it under ``perturbation``: the anatomy moved, path and candidates kept.

    Parameters
    ----------
    scene : Scene
        The planned scene, base frame, metres.
    perturbation : Perturbation

    Returns
    -------
    Scene
        The same scene with ``forbidden`` (M, 3), ``tumour_center`` (3,), ``tumour_cloud``, ``kidney_cloud`` and
        the body mesh's ``body_vertices`` (V, 3; the patient's skin moves with the registration error, not with
        an organ's shift) moved; everything else (path, candidates, settings, weights) is the same object.
    """
    R, offset = perturbation.rigid()

    def moved(points: np.ndarray, shift: Sequence[float]) -> np.ndarray:
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        return points @ R.T + offset + np.asarray(shift)

    zero = (0.0, 0.0, 0.0)
    return replace(
        scene, forbidden=moved(scene.forbidden, perturbation.forbidden_shift),
        tumour_center=moved(scene.tumour_center, perturbation.tumour_shift)[0],
        tumour_cloud=moved(scene.tumour_cloud, perturbation.tumour_shift),
        kidney_cloud=moved(scene.kidney_cloud, zero), body_vertices=moved(scene.body_vertices, zero),
    )


@dataclass(frozen=True)
class PerturbationModel:
    """The uncertainty study's model: N seeded draws of a :class:`Perturbation` (every sigma per axis).

    Attributes
    ----------
    draws : int
        N >= 1, the perturbed scenes per candidate.
    rot_sigma_deg, trans_sigma_mm : float
        Registration error: sigma of each rotation-vector component (deg) and of each translation component
        (mm), both >= 0.
    centre : (3,) tuple or None
        Centre of the registration rotation, base frame, m; None: the tumour centre (the anatomy's middle).
    forbidden_shift_sigma_mm, tumour_shift_sigma_mm : float
        Organ shift: sigma of each component of the forbidden cloud's and of the tumour's own shift (mm).
    seed : int
        Seed of the numpy Generator; the same seed gives the same draws, bit for bit.
    """

    draws: int = 32
    rot_sigma_deg: float = 0.0
    trans_sigma_mm: float = 0.0
    centre: tuple[float, float, float] | None = None
    forbidden_shift_sigma_mm: float = 0.0
    tumour_shift_sigma_mm: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if int(self.draws) != self.draws or self.draws < 1:
            raise ValueError(f"uncertainty.draws: must be a positive integer, got {self.draws}")
        for name in ("rot_sigma_deg", "trans_sigma_mm", "forbidden_shift_sigma_mm", "tumour_shift_sigma_mm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"uncertainty.{name}: must be finite and >= 0, got {value}")
        if self.centre is not None:
            object.__setattr__(self, "centre", _vec3(self.centre, "uncertainty.centre"))

    def sample(self, scene: Scene) -> tuple[Perturbation, ...]:
        """The N draws for ``scene`` (its tumour centre is the default rotation centre).

        Always 12 standard normals per draw, in the order rotation, translation, forbidden shift, tumour shift,
        each scaled by its sigma: a zero sigma gives exact zeros and leaves the other draws unchanged.
        """
        rng = np.random.default_rng(self.seed)
        normals = rng.standard_normal((self.draws, 4, 3))
        sigmas = np.array([math.radians(self.rot_sigma_deg), self.trans_sigma_mm * 1e-3,
                           self.forbidden_shift_sigma_mm * 1e-3, self.tumour_shift_sigma_mm * 1e-3])
        values = normals * sigmas[None, :, None]
        centre = self.centre if self.centre is not None else _vec3(scene.tumour_center, "scene.tumour_center")
        return tuple(
            Perturbation(rotation_vector=_vec3(v[0], "rotation"), translation=_vec3(v[1], "translation"),
                         centre=centre, forbidden_shift=_vec3(v[2], "forbidden shift"),
                         tumour_shift=_vec3(v[3], "tumour shift"))
            for v in values
        )

    def to_json(self) -> dict[str, Any]:
        return {"draws": self.draws, "rot_sigma_deg": self.rot_sigma_deg, "trans_sigma_mm": self.trans_sigma_mm,
                "centre": None if self.centre is None else list(self.centre),
                "forbidden_shift_sigma_mm": self.forbidden_shift_sigma_mm,
                "tumour_shift_sigma_mm": self.tumour_shift_sigma_mm, "seed": self.seed}


@dataclass(frozen=True)
class DrawResult:
    """One (candidate, draw) rollout of a study: outcome, F (NaN when excluded), min distance (m, NaN if none)."""

    candidate_id: int
    draw: int
    outcome: Outcome
    f: float
    min_forbidden_distance_m: float

    @property
    def feasible(self) -> bool:
        return self.outcome is Outcome.FEASIBLE

    def to_json(self) -> dict[str, Any]:
        return {"candidate_id": self.candidate_id, "draw": self.draw, "reason": self.outcome.label,
                "F": _finite(self.f), "min_forbidden_distance_m": _finite(self.min_forbidden_distance_m)}


def draw_result(candidate_id: int, draw: int, result: RolloutResult, weights: CostWeights) -> DrawResult:
    """A rollout of a perturbed scene as a :class:`DrawResult` (F by eq 26 with ``weights``)."""
    f = cost_terms(result.sets, weights).f if result.feasible else math.nan
    return DrawResult(candidate_id=candidate_id, draw=draw, outcome=result.outcome, f=f,
                      min_forbidden_distance_m=float(result.min_forbidden_distance_m))


# Outcomes that depend on the robot's motion only, which no anatomy displacement changes (see the module notes).
_MOTION_OUTCOMES = (Outcome.IK_FAILED, Outcome.UNREACHABLE, Outcome.TRACKING_DIVERGED)


def contenders(plan: PlanRanking, limit: int = 0) -> list[int]:
    """The candidates an uncertainty study draws for, best nominal F first.

    A candidate excluded by its own motion (IK failed, unreachable, tracking diverged) is excluded in every
    draw, since the anatomy does not move the robot: it gets no draws (P(feasible) = 0). ``limit`` > 0 keeps
    only the ``limit`` best (feasible by nominal F, then the ones the forbidden region excluded): a bound on
    the study's cost, stated in its answer.
    """
    feasible = sorted((r for r in plan.candidates if r.feasible), key=lambda r: (r.cost.f, r.candidate_id))  # type: ignore[union-attr]
    others = [r for r in plan.candidates if not r.feasible and r.outcome not in _MOTION_OUTCOMES]
    ids = [r.candidate_id for r in (*feasible, *others)]
    return ids[:limit] if limit > 0 else ids


@dataclass(frozen=True)
class CandidateRobustness:
    """One candidate over the draws. F statistics are over its feasible draws (NaN when it has none); the
    worst minimum distance over every draw that reached the anatomy check (m; NaN when none did)."""

    candidate_id: int
    draws: int
    p_feasible: float
    f_mean: float
    f_p90: float
    f_worst: float
    worst_min_distance_m: float
    nominal_f: float

    def to_json(self) -> dict[str, Any]:
        return {"candidate_id": self.candidate_id, "draws": self.draws, "p_feasible": self.p_feasible,
                "F_mean": _finite(self.f_mean), "F_p90": _finite(self.f_p90), "F_worst": _finite(self.f_worst),
                "worst_min_distance_m": _finite(self.worst_min_distance_m), "F_nominal": _finite(self.nominal_f)}


@dataclass(frozen=True)
class UncertaintyStudy:
    """The answer of an uncertainty study.

    ``robust_id``: by :data:`ROBUST_RULE` among the studied candidates; ``nominal_id``: the plan's optimum.
    ``studied``: the candidate ids that got draws; the others are excluded by their own motion or beyond the
    study's ``limit``.
    """

    model: PerturbationModel
    perturbations: tuple[Perturbation, ...]
    draws: tuple[DrawResult, ...]
    candidates: tuple[CandidateRobustness, ...]
    studied: tuple[int, ...]
    robust_id: int | None
    rule: str
    nominal_id: int | None

    def of(self, candidate_id: int | None) -> CandidateRobustness | None:
        return next((c for c in self.candidates if c.candidate_id == candidate_id), None)

    def to_json(self) -> dict[str, Any]:
        robust, nominal = self.of(self.robust_id), self.of(self.nominal_id)
        return {
            "model": self.model.to_json(), "rule": self.rule, "robust_candidate_id": self.robust_id,
            "robust_p_feasible": robust.p_feasible if robust else None, "nominal_candidate_id": self.nominal_id,
            "nominal_p_feasible": nominal.p_feasible if nominal else None, "studied": list(self.studied),
            "candidates": [c.to_json() for c in self.candidates],
            "perturbations": [p.to_json() for p in self.perturbations],
            "draws": [d.to_json() for d in self.draws],
        }


ROBUST_RULE = (f"least 90th-percentile F among candidates feasible in >= {ROBUST_MIN_PROBABILITY:.0%} of the "
               f"draws; if none: the most often feasible, then least 90th-percentile F")


def _robustness(candidate_id: int, draws: Sequence[DrawResult], nominal_f: float) -> CandidateRobustness:
    f = np.array([d.f for d in draws if d.feasible])
    distances = np.array([d.min_forbidden_distance_m for d in draws])
    distances = distances[np.isfinite(distances)]
    return CandidateRobustness(
        candidate_id=candidate_id, draws=len(draws),
        p_feasible=float(len(f) / len(draws)) if draws else 0.0,
        f_mean=float(f.mean()) if len(f) else math.nan,
        f_p90=float(np.percentile(f, 90.0)) if len(f) else math.nan,
        f_worst=float(f.max()) if len(f) else math.nan,
        worst_min_distance_m=float(distances.min()) if len(distances) else math.nan,
        nominal_f=nominal_f,
    )


def summarize_uncertainty(
    plan: PlanRanking, model: PerturbationModel, perturbations: Sequence[Perturbation],
    results: Mapping[tuple[int, int], DrawResult], studied: Sequence[int],
) -> UncertaintyStudy:
    """The study from its draws (whoever ran them: this process, worker processes or the graph's workers).

    Parameters
    ----------
    plan : PlanRanking
        The nominal plan (its optimum is the nominal optimum).
    model, perturbations : the model and its N draws (``model.sample``).
    results : mapping (candidate_id, draw) -> DrawResult, one for every studied candidate and draw.
    studied : the candidate ids that were drawn for (:func:`contenders`).

    The robust optimum (:data:`ROBUST_RULE`): the least 90th-percentile F among candidates feasible in at least
    95 % of the draws -- the 90th percentile bounds the cost a surgeon will meet in 9 of 10 rooms without
    hanging on one extreme draw, and the feasibility bar keeps a candidate that touches the forbidden region
    out; when no candidate clears the bar, the most often feasible one (ties by 90th-percentile F).
    """
    n = len(perturbations)
    rows: list[CandidateRobustness] = []
    for record in plan.candidates:
        cid = record.candidate_id
        nominal_f = record.cost.f if record.cost is not None else math.nan
        draws = [results[(cid, d)] for d in range(n)] if cid in studied else []
        rows.append(_robustness(cid, draws, nominal_f))
    ranked = [r for r in rows if r.candidate_id in studied and r.p_feasible > 0.0]
    robust = None
    qualified = [r for r in ranked if r.p_feasible >= ROBUST_MIN_PROBABILITY]
    if qualified:
        robust = min(qualified, key=lambda r: (r.f_p90, r.candidate_id))
    elif ranked:
        robust = min(ranked, key=lambda r: (-r.p_feasible, r.f_p90, r.candidate_id))
    ordered = tuple(results[(cid, d)] for cid in studied for d in range(n))
    return UncertaintyStudy(
        model=model, perturbations=tuple(perturbations), draws=ordered, candidates=tuple(rows),
        studied=tuple(studied), robust_id=robust.candidate_id if robust else None, rule=ROBUST_RULE,
        nominal_id=plan.optimal_id,
    )


def uncertainty_jobs(scene: Scene, perturbations: Sequence[Perturbation],
                     studied: Sequence[int]) -> list[tuple[int, int, Scene, np.ndarray]]:
    """Every rollout of a study: ``(candidate_id, draw, perturbed scene, incision point (3,))``, draw-major
    (one perturbed scene serves every candidate of its draw)."""
    jobs: list[tuple[int, int, Scene, np.ndarray]] = []
    for d, perturbation in enumerate(perturbations):
        perturbed = apply_perturbation(scene, perturbation)
        jobs.extend((cid, d, perturbed, scene.candidates.points[cid]) for cid in studied)
    return jobs


def run_uncertainty(
    scene: Scene, plan: PlanRanking, model: PerturbationModel, *,
    run: Callable[[list[tuple[Scene, np.ndarray]]], list[RolloutResult]], limit: int = 0,
) -> UncertaintyStudy:
    """Draw, run every (candidate, draw) rollout with ``run`` (e.g. ``search.run_rollouts`` with an engine and
    processes), summarise. ``plan`` is the nominal plan of ``scene``; ``limit`` as in :func:`contenders`."""
    perturbations = model.sample(scene)
    studied = contenders(plan, limit)
    jobs = uncertainty_jobs(scene, perturbations, studied)
    outcomes = run([(job_scene, point) for _, _, job_scene, point in jobs])
    return uncertainty_from_rollouts(plan, model, perturbations, studied,
                                     [(cid, d) for cid, d, _, _ in jobs], outcomes)


def uncertainty_from_rollouts(
    plan: PlanRanking, model: PerturbationModel, perturbations: Sequence[Perturbation], studied: Sequence[int],
    keys: Sequence[tuple[int, int]], outcomes: Sequence[RolloutResult],
) -> UncertaintyStudy:
    """The study from the rollouts of its jobs, ``keys[i]`` = (candidate id, draw) of ``outcomes[i]``, scored
    with the plan's weights; whoever ran them (this process, worker processes, the graph's workers)."""
    results = {(cid, d): draw_result(cid, d, result, plan.weights)
               for (cid, d), result in zip(keys, outcomes, strict=True)}
    return summarize_uncertainty(plan, model, perturbations, results, studied)


# ----------------------------------------------------------------------------------------- weight sensitivity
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


# ---------------------------------------------------------------------------------------------- base placement
@dataclass(frozen=True)
class BasePose:
    """A robot base pose in the planning frame (the frame the scene is given in): origin (3,) m, yaw about z (rad).

    The planning frame is the nominal base (``BasePose()`` leaves the scene as it is); a base on the floor beside
    the table is a translation and a yaw.
    """

    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "origin", _vec3(self.origin, "base.origin"))
        if not math.isfinite(self.yaw):
            raise ValueError(f"base.yaw: must be finite, got {self.yaw}")

    def rotation(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def to_json(self) -> dict[str, Any]:
        return {"origin": list(self.origin), "yaw": self.yaw}


def scene_in_base(scene: Scene, base: BasePose) -> Scene:
    """The whole scene (clouds, tumour, body mesh, path, candidates, grid) in the frame of a robot at ``base``.

    Every point ``p`` of the planning frame becomes ``R^T (p - o)`` (R the base's yaw, o its origin), every
    orientation ``R^T R_p``; the robot, its seed and the settings are the same, so the costs are those of the
    robot placed at ``base``. Moving the base and the whole scene by the same rigid motion changes nothing.
    """
    R = base.rotation()
    o = np.asarray(base.origin)

    def points(p: np.ndarray) -> np.ndarray:
        return (np.asarray(p, dtype=float).reshape(-1, 3) - o) @ R

    poses = np.asarray(scene.path_poses, dtype=float).copy()
    poses[:, :3] = points(poses[:, :3])
    if base.yaw != 0.0:  # without a turn the orientations stay bit for bit (no quaternion round trip)
        poses[:, 3:] = [matrix_to_quat(R.T @ quat_to_matrix(q / np.linalg.norm(q))) for q in poses[:, 3:]]
    grid = scene.grid
    if grid is not None:
        grid = replace(grid, origin=_vec3(points(np.asarray(grid.origin))[0], "grid.origin"),
                       axis_1=_vec3(R.T @ np.asarray(grid.axis_1), "grid.axis_1"),
                       axis_2=_vec3(R.T @ np.asarray(grid.axis_2), "grid.axis_2"))
    candidates = Candidates(points=points(scene.candidates.points), indices=scene.candidates.indices)
    return replace(
        scene, forbidden=points(scene.forbidden), tumour_center=points(scene.tumour_center)[0],
        tumour_cloud=points(scene.tumour_cloud), kidney_cloud=points(scene.kidney_cloud), path_poses=poses,
        candidates=candidates, grid=grid, body_vertices=points(scene.body_vertices),
    )


def base_grid(text: str) -> tuple[BasePose, ...]:
    """Base poses from ``X0:X1:NX,Y0:Y1:NY[,Z[,YAW_DEG]]`` (a grid on the floor, m and degrees) or from a list
    ``x,y,z[,yaw_deg];x,y,z...``.

    Raises
    ------
    ValueError
        ``--bases: ...`` naming what could not be read.
    """
    try:
        if ":" in text:
            parts = text.split(",")
            (x0, x1, nx), (y0, y1, ny) = (p.split(":") for p in parts[:2])
            z = float(parts[2]) if len(parts) > 2 else 0.0
            yaw = math.radians(float(parts[3])) if len(parts) > 3 else 0.0
            xs = np.linspace(float(x0), float(x1), int(nx))
            ys = np.linspace(float(y0), float(y1), int(ny))
            return tuple(BasePose(origin=(float(x), float(y), z), yaw=yaw) for x in xs for y in ys)
        poses = []
        for item in filter(None, (t.strip() for t in text.split(";"))):
            values = [float(v) for v in item.split(",")]
            if len(values) not in (3, 4):
                raise ValueError(f"a base is x,y,z[,yaw_deg], got {item!r}")
            poses.append(BasePose(origin=(values[0], values[1], values[2]),
                                  yaw=math.radians(values[3]) if len(values) == 4 else 0.0))
        if not poses:
            raise ValueError("no base pose")
        return tuple(poses)
    except ValueError as error:
        raise ValueError(f"--bases: expected X0:X1:NX,Y0:Y1:NY[,Z[,YAW_DEG]] or x,y,z[,yaw];..., got {text!r} "
                         f"({error})") from error


@dataclass(frozen=True)
class BaseStudy:
    """Every (base, candidate) pair: ``table[b][k]`` is candidate k's record from base b.

    ``best``: the (base index, candidate id) of the least F over every pair, None when nothing is feasible;
    ``unreachable``: the bases from which every candidate is unreachable or fails its IK.
    """

    bases: tuple[BasePose, ...]
    table: tuple[tuple[CandidateRecord, ...], ...]
    best: tuple[int, int] | None
    unreachable: tuple[int, ...]

    def to_json(self) -> dict[str, Any]:
        rows = []
        for b, (base, records) in enumerate(zip(self.bases, self.table, strict=True)):
            optimum = min((r for r in records if r.cost is not None), key=lambda r: r.cost.f,  # type: ignore[union-attr]
                          default=None)
            rows.append({
                "base": base.to_json(), "unreachable": b in self.unreachable,
                "optimal_candidate_id": optimum.candidate_id if optimum else None,
                "F": [r.cost.f if r.cost is not None else None for r in records],
                "reason": [r.outcome.label for r in records],
            })
        best = None
        if self.best is not None:
            b, k = self.best
            best = {"base_index": b, "base": self.bases[b].to_json(), "candidate_id": k,
                    "F": self.table[b][k].cost.f}  # type: ignore[union-attr]
        return {"best": best, "unreachable_bases": list(self.unreachable), "bases": rows}


_NO_REACH = (Outcome.UNREACHABLE, Outcome.IK_FAILED)


def summarize_bases(bases: Sequence[BasePose], table: Sequence[Sequence[CandidateRecord]]) -> BaseStudy:
    """The base study from its records (``table[b][k]``, as scored by ``search.record_from_rollout``)."""
    best: tuple[int, int] | None = None
    best_f = math.inf
    unreachable = []
    for b, records in enumerate(table):
        if all(r.outcome in _NO_REACH for r in records):
            unreachable.append(b)
        for r in records:
            if r.cost is not None and r.cost.f < best_f:
                best, best_f = (b, r.candidate_id), r.cost.f
    return BaseStudy(bases=tuple(bases), table=tuple(tuple(r) for r in table), best=best,
                     unreachable=tuple(unreachable))


def run_bases(
    scene: Scene, bases: Sequence[BasePose], *,
    run: Callable[[list[tuple[Scene, np.ndarray]]], list[RolloutResult]],
) -> BaseStudy:
    """Every candidate from every base (``len(bases) x K`` rollouts through ``run``), summarised."""
    return bases_from_rollouts(scene, bases, run([(s, point) for _, _, s, point in base_jobs(scene, bases)]))


def base_jobs(scene: Scene, bases: Sequence[BasePose]) -> list[tuple[int, int, Scene, np.ndarray]]:
    """Every rollout of a base study: ``(base number, candidate id, scene in that base's frame, incision point
    (3,) in that frame)``, base-major."""
    jobs: list[tuple[int, int, Scene, np.ndarray]] = []
    for b, base in enumerate(bases):
        moved = scene_in_base(scene, base)
        jobs.extend((b, k, moved, moved.candidates.points[k]) for k in range(len(scene.candidates)))
    return jobs


def bases_from_rollouts(scene: Scene, bases: Sequence[BasePose], outcomes: Sequence[RolloutResult]) -> BaseStudy:
    """The base study from the rollouts of :func:`base_jobs` (in its order), scored with the scene's weights."""
    k_count = len(scene.candidates)
    if len(outcomes) != len(bases) * k_count:
        raise ValueError(f"bases: {len(outcomes)} rollouts for {len(bases)} bases x {k_count} candidates")
    table = [[record_from_rollout(k, scene.candidates.indices[k], outcomes[b * k_count + k], scene.weights)
              for k in range(k_count)] for b in range(len(bases))]
    return summarize_bases(bases, table)
