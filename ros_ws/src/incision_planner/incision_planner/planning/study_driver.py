"""A call's studies through the graph, without ROS: the study jobs to hand out once the nominal plan is
ranked, the driver that runs them through the plan session (:class:`StudyDriver`), and the answer.

Every rollout of a study is an ordinary job for the simulator workers (so more workers make it faster, with
no code change): a (candidate, draw) job of the uncertainty study carries the draw's anatomy displacement, a
(base, candidate) job of the base study carries the base pose and the candidate in that base's frame. The
jobs, the scoring and the summaries are those of the offline plan (:mod:`..core.studies`: the same draws of
the same seed, the same functions), so the graph's answer is the offline answer.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, Generic, Protocol

import numpy as np

from ..core.metrics import CostWeights
from ..core.model import CandidateRecord, PlanRanking, RolloutResult, Scene
from ..core.studies.bases import BasePose, base_jobs, bases_from_rollouts
from ..core.studies.convergence import convergence_from_rollouts, convergence_jobs
from ..core.studies.uncertainty import (
    Perturbation,
    PerturbationModel,
    UncertaintyStudy,
    contenders,
    uncertainty_from_rollouts,
    uncertainty_jobs,
)
from ..core.studies.weights import weight_sensitivity
from .bounds import RequestBounds, check_count
from .session import PlanVerdict, ResultT, Session, Verdict

__all__ = ["StudiedCall", "StudyAnswer", "StudyDriver", "StudyJob", "StudyRun", "StudySpec", "check_study",
           "study_answer", "study_jobs"]


@dataclass(frozen=True)
class StudySpec:
    """What one call asks to study (all off by default).

    model : the uncertainty study's model, None for none.   limit : draw for the ``limit`` best nominal
    candidates only (0: every candidate the anatomy can change; :func:`..core.studies.contenders`).
    factor_range : (low, high) factors of the weight-sensitivity study, None for none.
    bases : the base poses of the base-placement study (planning frame), empty for none.
    convergence : re-run this many of the best candidates at dt/2 (0: no convergence check).
    """

    model: PerturbationModel | None = None
    limit: int = 0
    factor_range: tuple[float, float] | None = None
    bases: tuple[BasePose, ...] = ()
    convergence: int = 0

    @property
    def asked(self) -> bool:
        return self.model is not None or self.factor_range is not None or bool(self.bases) or self.convergence > 0

    def draw_rollouts(self, candidates: int) -> int:
        """The most (candidate, draw) rollouts the uncertainty study may run for ``candidates`` candidates."""
        if self.model is None:
            return 0
        return self.model.draws * (min(self.limit, candidates) if self.limit > 0 else candidates)

    def rollouts(self, candidates: int) -> int:
        """The study rollouts the call expects: its most draws, its (base, candidate) pairs and its dt/2 re-runs
        (:meth:`convergence_rollouts`)."""
        return self.draw_rollouts(candidates) + len(self.bases) * candidates + self.convergence_rollouts(candidates)

    def convergence_rollouts(self, candidates: int) -> int:
        """The dt/2 re-runs the call expects: the ``convergence`` best (the weight intervals' runners-up among the
        others are known once the plan is ranked: the study's start counts them exactly)."""
        return min(self.convergence, candidates)


def check_study(spec: StudySpec, candidates: int, bounds: RequestBounds) -> None:
    """Refuse a study beyond ``max_study_draws`` rollouts, naming the request field (before anything runs).

    Raises
    ------
    RequestError
        e.g. ``"request.uncertainty_draws: 1920 study rollouts, more than max_study_draws = 1000"``.
    """
    check_count("request.uncertainty_draws", spec.draw_rollouts(candidates), "study rollouts",
                bounds.max_study_draws, "max_study_draws")
    check_count("request.bases", len(spec.bases) * candidates, "study rollouts", bounds.max_study_draws,
                "max_study_draws")


@dataclass(frozen=True)
class StudyJob:
    """One study rollout. point : (3,) the incision in the frame of the job's robot base, m.

    draw, perturbation : the uncertainty draw (-1 and None for a base job).
    base_number, base : the base study's base (-1 and None for a draw).
    dt_divisor : 2 for a re-run of the convergence check at dt/2 (1: the plan's dt).
    """

    candidate_id: int
    index: tuple[int, int]
    point: np.ndarray
    draw: int = -1
    perturbation: Perturbation | None = None
    base_number: int = -1
    base: BasePose | None = None
    dt_divisor: int = 1


@dataclass(frozen=True)
class StudyRun:
    """A call's study jobs, uncertainty draws first (draw-major, as offline), then (base, candidate) pairs, then
    the convergence check's dt/2 re-runs (best first)."""

    spec: StudySpec
    plan: PlanRanking
    perturbations: tuple[Perturbation, ...]
    studied: tuple[int, ...]
    jobs: tuple[StudyJob, ...]


@dataclass(frozen=True)
class StudyAnswer:
    """``studies``: the plan.json sections (``uncertainty``, ``weight_sensitivity``, ``bases``: the ``to_json``
    of core's answers); ``uncertainty``: the uncertainty study itself (None when not asked)."""

    studies: dict[str, Any]
    uncertainty: UncertaintyStudy | None


def study_jobs(spec: StudySpec, scene: Scene, plan: PlanRanking) -> StudyRun:
    """The study jobs of a call whose nominal ``plan`` of ``scene`` is ranked (weight sensitivity needs none)."""
    jobs: list[StudyJob] = []
    perturbations: tuple[Perturbation, ...] = ()
    studied: tuple[int, ...] = ()
    indices = scene.candidates.indices
    if spec.model is not None:
        perturbations = spec.model.sample(scene)
        studied = tuple(contenders(plan, spec.limit))
        for cid, d, _, point in uncertainty_jobs(scene, perturbations, studied):
            jobs.append(StudyJob(cid, (int(indices[cid][0]), int(indices[cid][1])), np.asarray(point, float),
                                 draw=d, perturbation=perturbations[d]))
    for b, k, _, point in base_jobs(scene, spec.bases):
        jobs.append(StudyJob(k, (int(indices[k][0]), int(indices[k][1])), np.asarray(point, float),
                             base_number=b, base=spec.bases[b]))
    if spec.convergence > 0 and plan.optimal_id is not None:
        for k, _, point in convergence_jobs(scene, plan, spec.convergence, spec.factor_range or (0.1, 10.0)):
            jobs.append(StudyJob(k, (int(indices[k][0]), int(indices[k][1])), point, dt_divisor=2))
    return StudyRun(spec=spec, plan=plan, perturbations=perturbations, studied=studied, jobs=tuple(jobs))


def study_answer(run: StudyRun, scene: Scene, outcomes: Sequence[RolloutResult]) -> StudyAnswer:
    """The studies' answer from the rollouts of ``run.jobs`` (in its order), by core's summaries.

    ``scene`` is the call's scene; draws and bases are scored with the weights the nominal plan was ranked with
    (``run.plan.weights``).
    """
    if len(outcomes) != len(run.jobs):
        raise ValueError(f"studies: {len(outcomes)} rollouts for {len(run.jobs)} jobs")
    spec, plan = run.spec, run.plan
    studies: dict[str, Any] = {}
    uncertainty = None
    draws = [i for i, job in enumerate(run.jobs) if job.perturbation is not None]
    if spec.model is not None:
        uncertainty = uncertainty_from_rollouts(
            plan, spec.model, run.perturbations, run.studied,
            [(run.jobs[i].candidate_id, run.jobs[i].draw) for i in draws], [outcomes[i] for i in draws])
        studies["uncertainty"] = uncertainty.to_json()
    if spec.factor_range is not None and plan.optimal_id is not None:
        studies["weight_sensitivity"] = [i.to_json() for i in
                                         weight_sensitivity(plan.candidates, plan.weights, spec.factor_range)]
    if spec.bases:
        at_bases = [outcomes[i] for i, job in enumerate(run.jobs) if job.base is not None]
        studies["bases"] = bases_from_rollouts(replace(scene, weights=plan.weights), spec.bases,
                                               at_bases).to_json()
    halved = [i for i, job in enumerate(run.jobs) if job.dt_divisor == 2]
    if spec.convergence > 0 and halved:
        studies["convergence"] = convergence_from_rollouts(
            plan, scene, [run.jobs[i].candidate_id for i in halved], [outcomes[i] for i in halved],
            spec.factor_range or (0.1, 10.0)).to_json()
    return StudyAnswer(studies=studies, uncertainty=uncertainty)


class StudiedCall(Protocol):
    """What the driver reads of a call (:class:`..planning.intake.PlanCall`)."""

    @property
    def plan_id(self) -> str: ...

    @property
    def scene(self) -> Scene: ...

    @property
    def study(self) -> StudySpec: ...


class StudyDriver(Generic[ResultT]):
    """The studies of the plans in flight, run through the plan ``session``: one :class:`StudyRun` per ranked
    plan whose call asks for a study, its jobs handed out and its results taken in like the candidates'.

    record_of : a candidate's accepted result scored with the ranking's weights, as core's record (with its
        per-step sets, which the weight sensitivity needs; the scorer's scores carry none).
    rollout_of : a study job's accepted result as core's RolloutResult.
    """

    def __init__(self, session: Session[ResultT, Any], record_of: Callable[[ResultT, CostWeights], CandidateRecord],
                 rollout_of: Callable[[ResultT], RolloutResult]) -> None:
        self._session, self._record_of, self._rollout_of = session, record_of, rollout_of
        self._runs: dict[str, StudyRun] = {}  # the running studies, by plan id

    def nominal_plan(self, call: StudiedCall, weights: CostWeights, optimal_id: int) -> PlanRanking:
        """The ranked plan as core's PlanRanking: every candidate's result scored with the ranking's ``weights``;
        ``optimal_id`` the ranking's optimum (-1: none feasible)."""
        results = self._session.nominal_results(call.plan_id)
        records = tuple(self._record_of(results[k], weights) for k in range(len(call.scene.candidates)))
        return PlanRanking(candidates=records, optimal_id=optimal_id if optimal_id >= 0 else None, weights=weights,
                          settings={}, wall_time_s=0.0)

    def start(self, call: StudiedCall, weights: CostWeights, optimal_id: int, now: float,
              on_finish: Callable[[Verdict], None]) -> StudyRun:
        """Queue the study jobs of a ranked call (:meth:`Session.start_study`); ``on_finish(verdict)`` once."""
        run = study_jobs(call.study, call.scene, self.nominal_plan(call, weights, optimal_id))
        self._runs[call.plan_id] = run
        try:
            self._session.start_study(call.plan_id, [j.candidate_id for j in run.jobs],
                                      np.array([j.index for j in run.jobs], dtype=int).reshape(-1, 2),
                                      np.array([j.point for j in run.jobs], dtype=float).reshape(-1, 3),
                                      now, on_finish,
                                      steps=[call.scene.settings.steps * j.dt_divisor for j in run.jobs])
        except BaseException:
            del self._runs[call.plan_id]
            raise
        return run

    def job(self, plan_id: str, study_job: int) -> StudyJob | None:
        """Job ``study_job`` of the plan's study (what its RolloutJob carries); None when the study is over."""
        run = self._runs.get(plan_id)
        return None if run is None else run.jobs[study_job]

    def end(self, plan_id: str) -> None:
        """The plan's study is over (finished, or its call dropped): its jobs are handed out no more."""
        self._runs.pop(plan_id, None)

    def answer(self, call: StudiedCall, run: StudyRun, verdict: Verdict) -> StudyAnswer | None:
        """The studies' answer once ``run`` finished with ``verdict``; None, noted in the plan's answer, when it
        failed (the ranking stands)."""
        if verdict.kind is not PlanVerdict.DONE:
            self._session.note(call.plan_id, f"studies not done: {verdict.reason}")
            return None
        outcomes = [self._rollout_of(m) for m in self._session.study_results(call.plan_id)]
        return study_answer(run, call.scene, outcomes)
