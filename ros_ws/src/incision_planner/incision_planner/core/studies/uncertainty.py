"""The uncertainty study: registration error and organ shift drawn N times, every studied candidate rolled out
on the same N displaced anatomies (common random numbers), summarised as P(feasible) and F percentiles.

The robot executes the plan in its base frame (incision and tool-tip path fixed there) while the anatomy
(forbidden clouds, tumour) is displaced: a rigid registration error (rotation vector, sigma ``rot_sigma_rad``
per axis about ``centre``, then a translation, sigma ``trans_sigma_m``) plus optional per-region shifts.
Why this model: ``doc/design.md``. Points in the base frame, metres.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..metrics import CostWeights, cost_terms
from ..model import Outcome, PlanRanking, RolloutResult, Scene
from .common import json_number, rotation_matrix, vec3

__all__ = [
    "ROBUST_MIN_PROBABILITY",
    "ROBUST_RULE",
    "CandidateRobustness",
    "DrawResult",
    "Perturbation",
    "PerturbationModel",
    "UncertaintyStudy",
    "apply_perturbation",
    "contenders",
    "draw_result",
    "run_uncertainty",
    "summarize_uncertainty",
    "uncertainty_from_rollouts",
    "uncertainty_jobs",
]

# The robust optimum must stay feasible in at least this share of the draws (31 of 32).
ROBUST_MIN_PROBABILITY = 0.95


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
            object.__setattr__(self, name, vec3(getattr(self, name), f"perturbation.{name}"))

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
    """The uncertainty study's model: N seeded draws of a :class:`Perturbation` (every sigma per axis, SI).

    Attributes
    ----------
    draws : int
        N >= 1, the perturbed scenes per candidate.
    rot_sigma_rad, trans_sigma_m : float
        Registration error: sigma of each rotation-vector component (rad) and of each translation component
        (m), both >= 0.
    centre : (3,) tuple or None
        Centre of the registration rotation, base frame, m; None: the tumour centre (the anatomy's middle).
    forbidden_shift_sigma_m, tumour_shift_sigma_m : float
        Organ shift: sigma of each component of the forbidden cloud's and of the tumour's own shift (m).
    seed : int
        Seed of the numpy Generator; the same seed gives the same draws, bit for bit.

    :meth:`clinical` builds one from the clinical units of the CLI (deg, mm).
    """

    draws: int = 32
    rot_sigma_rad: float = 0.0
    trans_sigma_m: float = 0.0
    centre: tuple[float, float, float] | None = None
    forbidden_shift_sigma_m: float = 0.0
    tumour_shift_sigma_m: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if int(self.draws) != self.draws or self.draws < 1:
            raise ValueError(f"uncertainty.draws: must be a positive integer, got {self.draws}")
        for name in _SIGMAS:
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"uncertainty.{name}: must be finite and >= 0, got {value}")
        if self.centre is not None:
            object.__setattr__(self, "centre", vec3(self.centre, "uncertainty.centre"))

    @classmethod
    def clinical(cls, draws: int = 32, rot_sigma_deg: float = 0.0, trans_sigma_mm: float = 0.0,
                 centre: tuple[float, float, float] | None = None, forbidden_shift_sigma_mm: float = 0.0,
                 tumour_shift_sigma_mm: float = 0.0, seed: int = 0) -> PerturbationModel:
        """The model from sigmas in deg (rotation) and mm (translation, shifts); ValueError names the deg/mm
        value that is not finite and >= 0."""
        given = {"rot_sigma_deg": rot_sigma_deg, "trans_sigma_mm": trans_sigma_mm,
                 "forbidden_shift_sigma_mm": forbidden_shift_sigma_mm, "tumour_shift_sigma_mm": tumour_shift_sigma_mm}
        for name, value in given.items():
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"uncertainty.{name}: must be finite and >= 0, got {value}")
        return cls(draws=draws, rot_sigma_rad=math.radians(rot_sigma_deg), trans_sigma_m=trans_sigma_mm * 1e-3,
                   centre=centre, forbidden_shift_sigma_m=forbidden_shift_sigma_mm * 1e-3,
                   tumour_shift_sigma_m=tumour_shift_sigma_mm * 1e-3, seed=seed)

    @property
    def perturbs(self) -> bool:
        """Whether a draw can differ from the nominal scene: some sigma is above 0."""
        return any(getattr(self, name) > 0.0 for name in _SIGMAS)

    def check_perturbs(self) -> None:
        """Refuse a study of nothing: with every sigma 0 every draw is the nominal scene (P(feasible) 0 or 1).

        Raises
        ------
        ValueError
            ``"uncertainty: every sigma is 0, so every draw is the nominal scene; give at least one"``.
        """
        if not self.perturbs:
            raise ValueError(f"{NO_SIGMA_FIELD}: {NO_SIGMA_REASON}")

    def describe(self) -> str:
        """One line of the model in clinical units (deg, mm), as the study runs it."""
        centre = "the tumour centre" if self.centre is None else f"{list(self.centre)} m"
        return (f"uncertainty model: {self.draws} draws per candidate, registration rotation sigma "
                f"{_clinical(math.degrees(self.rot_sigma_rad)):g} deg per axis about {centre}, translation sigma "
                f"{_clinical(self.trans_sigma_m * 1e3):g} mm, forbidden shift sigma "
                f"{_clinical(self.forbidden_shift_sigma_m * 1e3):g} mm, tumour shift sigma "
                f"{_clinical(self.tumour_shift_sigma_m * 1e3):g} mm (per axis), seed {self.seed}")

    def sample(self, scene: Scene) -> tuple[Perturbation, ...]:
        """The N draws for ``scene`` (its tumour centre is the default rotation centre).

        Always 12 standard normals per draw, in the order rotation, translation, forbidden shift, tumour shift,
        each scaled by its sigma: a zero sigma gives exact zeros and leaves the other draws unchanged.
        """
        rng = np.random.default_rng(self.seed)
        normals = rng.standard_normal((self.draws, 4, 3))
        sigmas = np.array([self.rot_sigma_rad, self.trans_sigma_m, self.forbidden_shift_sigma_m,
                           self.tumour_shift_sigma_m])
        values = normals * sigmas[None, :, None]
        centre = self.centre if self.centre is not None else vec3(scene.tumour_center, "scene.tumour_center")
        return tuple(
            Perturbation(rotation_vector=vec3(v[0], "rotation"), translation=vec3(v[1], "translation"),
                         centre=centre, forbidden_shift=vec3(v[2], "forbidden shift"),
                         tumour_shift=vec3(v[3], "tumour shift"))
            for v in values
        )

    def to_json(self) -> dict[str, Any]:
        """plan.json's ``uncertainty.model``: the SI sigmas (``_rad``, ``_m``) and, for readers of the earlier
        layout, the same in deg and mm (to 12 significant digits: the clinical value a user typed)."""
        return {"draws": self.draws, "rot_sigma_deg": _clinical(math.degrees(self.rot_sigma_rad)),
                "trans_sigma_mm": _clinical(self.trans_sigma_m * 1e3),
                "centre": None if self.centre is None else list(self.centre),
                "forbidden_shift_sigma_mm": _clinical(self.forbidden_shift_sigma_m * 1e3),
                "tumour_shift_sigma_mm": _clinical(self.tumour_shift_sigma_m * 1e3), "seed": self.seed,
                "rot_sigma_rad": self.rot_sigma_rad, "trans_sigma_m": self.trans_sigma_m,
                "forbidden_shift_sigma_m": self.forbidden_shift_sigma_m,
                "tumour_shift_sigma_m": self.tumour_shift_sigma_m}


_SIGMAS = ("rot_sigma_rad", "trans_sigma_m", "forbidden_shift_sigma_m", "tumour_shift_sigma_m")
#: The refusal of a study whose sigmas are all 0 (field, reason), offline and on the service.
NO_SIGMA_FIELD = "uncertainty"
NO_SIGMA_REASON = "every sigma is 0, so every draw is the nominal scene; give at least one"


def _clinical(value: float) -> float:
    """A deg or mm value converted back from SI, rounded to 12 significant digits (undoes the conversion's
    last-bit error: ``math.degrees(math.radians(3.0))`` is 2.9999999999999996)."""
    return float(f"{value:.12g}")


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
                "F": json_number(self.f), "min_forbidden_distance_m": json_number(self.min_forbidden_distance_m)}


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
                "F_mean": json_number(self.f_mean), "F_p90": json_number(self.f_p90),
                "F_worst": json_number(self.f_worst),
                "worst_min_distance_m": json_number(self.worst_min_distance_m),
                "F_nominal": json_number(self.nominal_f)}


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
