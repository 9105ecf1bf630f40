"""A plan's life cycle without ROS: its slot, its jobs, the results it accepts, and what became of it.

The planner node feeds a :class:`Session` what it hears (heartbeats, rollout results, the scorer's rankings) with
the time, and publishes what it hands back (jobs, results to send again); the session reads no clock and imports
no ROS, so every turn of a plan is tested with hand-made clocks. A plan: a slot (:class:`Slots`, at most
``max_plans`` at once, first come first served) -> one job per candidate through the
:class:`~.dispatch.Dispatcher` -> the scorer's complete ranking -> the optimum's job (``job_id`` = K, for the
worker that ran it) -> a verdict (:meth:`Session.verdict`), or a cancel at any time (:meth:`Session.cancel`);
study jobs (ids from K + 1) after the ranking. The stages in full: ``doc/design.md`` (The plan's life cycle).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Generic, NamedTuple, Protocol, TypeVar

import numpy as np

from ..core.model import Candidates
from .dispatch import Dispatcher


class RolloutReply(Protocol):
    """What the session reads of a worker's result (the fields of incision_msgs_py/RolloutResult)."""

    @property
    def plan_id(self) -> str: ...

    @property
    def job_id(self) -> int: ...

    @property
    def candidate_id(self) -> int: ...

    @property
    def worker(self) -> str: ...


ResultT = TypeVar("ResultT", bound=RolloutReply)
ScoresT = TypeVar("ScoresT")


@dataclass(frozen=True)
class SessionConfig:
    """The life-cycle settings (the planner's parameters of the same names; times in s).

    max_plans : plans run at once.   max_outstanding : jobs a worker holds at once.
    max_attempts : runs of one job before the plan gives it up (0 = never).
    worker_timeout_s : heartbeat silence after which a worker is gone.   job_timeout_s : 0 = never re-assign.
    no_worker_timeout_s, scorer_timeout_s, plan_timeout_s : see :meth:`Session.verdict`.
    """

    max_plans: int
    max_outstanding: int
    max_attempts: int
    worker_timeout_s: float
    job_timeout_s: float
    no_worker_timeout_s: float
    scorer_timeout_s: float
    plan_timeout_s: float

    def __post_init__(self) -> None:
        if self.job_timeout_s < 0:
            raise ValueError(f"job_timeout_s: must be >= 0, got {self.job_timeout_s}")
        for name in ("worker_timeout_s", "no_worker_timeout_s", "scorer_timeout_s", "plan_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be positive, got {getattr(self, name)}")
        if self.max_outstanding < 1:
            raise ValueError(f"max_outstanding: must be >= 1, got {self.max_outstanding}")
        if self.max_attempts < 0:
            raise ValueError(f"max_attempts: must be >= 0, got {self.max_attempts}")
        if self.max_plans < 1:
            raise ValueError(f"max_plans: must be >= 1, got {self.max_plans}")


class PlanVerdict(Enum):
    """What became of a plan (:meth:`Session.verdict`)."""

    RUNNING = "running"  # nothing to do yet
    DONE = "done"  # ranked, and the optimum's re-run is in (or no candidate is feasible)
    OPTIMUM_LOST = "optimum_lost"  # ranked, but the optimum's re-run failed: the ranking stands
    FAILED_ATTEMPTS = "failed_attempts"  # a job failed max_attempts times
    NO_WORKER = "no_worker"  # no simulator worker heard of for no_worker_timeout_s
    TIMED_OUT = "timed_out"  # the plan took longer than plan_timeout_s
    SCORER_SILENT = "scorer_silent"  # every candidate answered, no complete ranking within scorer_timeout_s
    RESEND = "resend"  # every candidate answered a while ago, the ranking is incomplete: send its results again
    CANCELLED = "cancelled"  # its caller cancelled it, or left (:meth:`Session.cancel`)

    @property
    def final(self) -> bool:
        """The plan ends with this verdict."""
        return self not in (PlanVerdict.RUNNING, PlanVerdict.RESEND)

    @property
    def ranked(self) -> bool:
        """The plan answers with the scorer's ranking (otherwise with the verdict's reason as its error)."""
        return self in (PlanVerdict.DONE, PlanVerdict.OPTIMUM_LOST)


class Verdict(NamedTuple):
    """A verdict and its reason: the caller's error for a failure, a note for OPTIMUM_LOST, else ""."""

    kind: PlanVerdict
    reason: str = ""


@dataclass(frozen=True)
class Ranking:
    """What the session needs of a scorer's ranking of one plan.

    complete : every candidate is scored.   scored : the candidate ids it carries (an interim ranking: those
    scored since the scorer's previous ranking of the plan; the session keeps their union).
    optimal_candidate_id : the optimum's candidate id; -1 when no candidate is feasible.
    """

    complete: bool
    scored: frozenset[int]
    optimal_candidate_id: int


@dataclass(frozen=True)
class JobOrder:
    """A job to publish, addressed to one worker. point : (3,) base frame, metres.

    optimum : the optimum's re-run: the worker publishes its joint trajectory as the plan's optimum.
    """

    plan_id: str
    job_id: int
    worker: str
    attempt: int
    candidate_id: int
    index: tuple[int, int]
    point: np.ndarray
    optimum: bool = False
    study_job: int = -1  # the job's number in its plan's study (see Session.start_study); -1: not a study job


class Intake(Enum):
    """What the session made of a worker's result."""

    NOT_OURS = "not_ours"  # no such plan here
    UNKNOWN_JOB = "unknown_job"  # no such job in the plan (or another candidate's)
    NOT_GIVEN = "not_given"  # a job the planner never handed to that worker (an impostor): ignored
    MALFORMED = "malformed"  # rejected: the job runs again, on another worker when one is live
    DUPLICATE = "duplicate"  # the job was done already (a slow worker finishing a re-assigned job)
    ACCEPTED = "accepted"  # a candidate's first valid result
    OPTIMUM = "optimum"  # the optimum's re-run
    CANCELLED = "cancelled"  # a result of a cancelled plan, still arriving: ignored
    STUDY = "study"  # a study job's first valid result


@dataclass(frozen=True)
class Received:
    """The intake of one result; ``problem`` for MALFORMED; the plan's (done, total) jobs (candidates, and the
    study jobs the call asks for) and its age (s) for ACCEPTED, OPTIMUM and STUDY."""

    intake: Intake
    problem: str = ""
    done: int = 0
    total: int = 0
    elapsed_s: float = 0.0


class Resend(NamedTuple, Generic[ResultT]):
    """Accepted results that the scorer's latest ranking lacks (``candidate_ids`` ascending): publish them again."""

    plan_id: str
    candidate_ids: list[int]
    results: list[ResultT]


class Slots:
    """At most ``size`` plans at once; further calls wait in line, first come, first served. Thread-safe."""

    def __init__(self, size: int) -> None:
        if size < 1:
            raise ValueError(f"max_plans: must be >= 1, got {size}")
        self.size = size
        self._running = 0  # plans holding a slot
        self._waiting: deque[Callable[[], None]] = deque()
        self._lock = threading.Lock()

    def acquire(self, on_granted: Callable[[], None]) -> int:
        """Take a slot. Returns 0 when one was free (``on_granted`` is not called), else the call's place in
        line (>= 1): ``on_granted`` is called when a finishing plan hands its slot over."""
        with self._lock:
            if self._running < self.size and not self._waiting:
                self._running += 1
                return 0
            self._waiting.append(on_granted)
            return len(self._waiting)

    def release(self) -> None:
        """A plan is over: its slot goes to the first call in line, or is free again."""
        with self._lock:
            waiter = self._waiting.popleft() if self._waiting else None
            if waiter is None:
                self._running -= 1
        if waiter is not None:
            waiter()

    def withdraw(self, on_granted: Callable[[], None]) -> bool:
        """A call leaves the line before its slot came (it was cancelled). False when it is not in line (its
        slot was granted already: it must :meth:`release` it)."""
        with self._lock:
            if on_granted not in self._waiting:
                return False
            self._waiting.remove(on_granted)
            return True

    @property
    def running(self) -> int:
        return self._running

    @property
    def waiting(self) -> int:
        return len(self._waiting)


@dataclass
class _Optimum(Generic[ResultT]):
    """The optimum's re-run: its dispatcher entry (a one-job plan of its own, ``key``), its job id in the plan,
    and its result."""

    key: str
    job_id: int
    candidate_id: int
    result: ResultT | None = None


@dataclass
class _PlanState(Generic[ResultT, ScoresT]):
    plan_id: str
    candidates: Candidates
    steps: int
    started: float
    on_finish: Callable[[Verdict], None]
    notes: list[str]
    last_result_at: float
    resent_at: float = -math.inf
    scorer_progress_at: float = -math.inf  # when a ranking last named a candidate not ranked before
    results: dict[int, ResultT] = field(default_factory=dict)  # the accepted result of each candidate
    scored: set[int] = field(default_factory=set)  # the candidates the scorer's rankings have named
    scores: ScoresT | None = None  # the latest ranking until the optimum's re-run starts: then the answer's
    ranking: Ranking | None = None
    optimum: _Optimum[ResultT] | None = None
    verdict: Verdict | None = None  # set once, when the plan ends
    study_expected: int = 0  # study jobs the call will run (an upper bound until the study starts)
    study: _Study[ResultT] | None = None


@dataclass
class _Study(Generic[ResultT]):
    """A plan's study jobs: a dispatcher entry of their own (``key``), job ``i`` of which is the plan's job
    ``first_job_id + i`` at candidate ``candidate_ids[i]``; results by ``i``; a verdict once, when it ends.
    ``steps[i]``: the steps of job ``i``'s feasible rollout (empty: the plan's steps for every job)."""

    key: str
    first_job_id: int
    candidate_ids: list[int]
    on_finish: Callable[[Verdict], None]
    steps: list[int] = field(default_factory=list)
    results: dict[int, ResultT] = field(default_factory=dict)
    verdict: Verdict | None = None


class Session(Generic[ResultT, ScoresT]):
    """The plans in flight and their workers. Thread-safe: the node's callbacks may call it from any thread.

    Parameters
    ----------
    config : the life-cycle settings.
    check : ``check(result, steps, point)`` -> why a worker's result cannot be used ("" if it can), for a job
        of ``steps`` steps at ``point`` (3,), base frame; a malformed result is rejected and its job re-run.
    """

    #: s; every candidate answered this long ago but the ranking is incomplete: re-send (at most this often)
    RESEND_AFTER_S = 2.0
    #: s; ticks further apart than this: the planner itself was not running (stopped, starved), and heartbeats
    #: that arrived meanwhile are still queued, so the workers' silence is counted from the resuming tick
    PAUSE_S = 1.0

    def __init__(self, config: SessionConfig, check: Callable[[ResultT, int, np.ndarray], str]) -> None:
        self.config = config
        self.dispatcher = Dispatcher(config.max_outstanding, config.worker_timeout_s, config.job_timeout_s,
                                     max_attempts=config.max_attempts)
        self.slots = Slots(config.max_plans)
        self._check = check
        self._plans: dict[str, _PlanState[ResultT, ScoresT]] = {}
        self._lock = threading.Lock()  # the plans' states; taken before the dispatcher's own lock, never after
        self._last_worker_seen = -math.inf
        self._last_tick: float | None = None
        self._resumed_at = -math.inf

    # ------------------------------------------------------------------ workers
    def heartbeat(self, worker: str, now: float, idle: bool) -> None:
        """A worker is alive; ``idle`` when it has no job running or queued."""
        self.dispatcher.heartbeat(worker, now, idle=idle)
        self._last_worker_seen = now

    def live_workers(self, now: float) -> list[str]:
        return self.dispatcher.live_workers(now)

    def heartbeat_ages(self, now: float) -> dict[str, float]:
        """Every worker heard of -> s since its last heartbeat."""
        return {worker: now - seen for worker, seen in self.dispatcher.heartbeats().items()}

    # ------------------------------------------------------------------ plans
    def start(self, plan_id: str, candidates: Candidates, steps: int, now: float,
              on_finish: Callable[[Verdict], None], notes: tuple[str, ...] = ()) -> None:
        """A plan of ``steps``-step rollouts at ``candidates`` (base frame), its jobs queued; ``on_finish`` is
        called once, with its final verdict (from whichever thread makes it final)."""
        with self._lock:
            if plan_id in self._plans:
                raise ValueError(f"plan_id: {plan_id!r} already in flight")
            self._plans[plan_id] = _PlanState(
                plan_id=plan_id, candidates=candidates, steps=steps, started=now, on_finish=on_finish,
                notes=list(notes), last_result_at=now,
            )
            self.dispatcher.add_plan(plan_id, candidates.points, candidates.indices, now)

    def remove(self, plan_id: str) -> None:
        """Forget a plan (its answer is out): later results for it are not ours."""
        with self._lock:
            plan = self._plans.pop(plan_id, None)
            if plan is not None:
                self._drop_jobs(plan)

    def note(self, plan_id: str, message: str) -> None:
        """A finding for the plan's answer (e.g. its recording failed)."""
        with self._lock:
            plan = self._plans.get(plan_id)
            if plan is not None:
                plan.notes.append(message)

    def notes(self, plan_id: str) -> list[str]:
        with self._lock:
            plan = self._plans.get(plan_id)
            return [] if plan is None else list(plan.notes)

    def scores(self, plan_id: str) -> ScoresT | None:
        """The ranking the plan answers with (the scorer's latest while it is not complete)."""
        with self._lock:
            plan = self._plans.get(plan_id)
            return None if plan is None else plan.scores

    # ------------------------------------------------------------------ jobs and results
    def dispatch(self, now: float) -> list[JobOrder]:
        """Hand pending jobs to workers with room: the orders to publish."""
        with self._lock:
            self._clock(now, tick=False)
            optimum_of = {p.optimum.key: p for p in self._plans.values() if p.optimum is not None}
            study_of = {p.study.key: p.study for p in self._plans.values() if p.study is not None}
            orders = []
            for job in self.dispatcher.assign(now):
                plan = optimum_of.get(job.plan_id)
                study = study_of.get(job.plan_id)
                if study is not None:
                    orders.append(JobOrder(job.plan_id.rpartition("/")[0], study.first_job_id + job.job_id,
                                           job.worker or "", job.attempt, study.candidate_ids[job.job_id],
                                           job.index, job.point, study_job=job.job_id))
                elif plan is None or plan.optimum is None:
                    orders.append(JobOrder(job.plan_id, job.job_id, job.worker or "", job.attempt, job.candidate_id,
                                           job.index, job.point))
                else:
                    orders.append(JobOrder(plan.plan_id, plan.optimum.job_id, job.worker or "", job.attempt,
                                           plan.optimum.candidate_id, job.index, job.point, optimum=True))
            return orders

    def on_result(self, result: ResultT, now: float) -> Received:
        """A worker's result: accepted (the first valid one per job), a duplicate, or malformed (re-run); only
        from a worker the job was handed to (any other is NOT_GIVEN, whatever it holds)."""
        study = self._study_intake(result, now)
        if study is not None:
            return study
        with self._lock:
            plan = self._plans.get(result.plan_id)
            if plan is None:
                return Received(Intake.NOT_OURS)
            if plan.verdict is not None and plan.verdict.kind is PlanVerdict.CANCELLED:
                return Received(Intake.CANCELLED)
            optimum = plan.optimum if plan.optimum is not None and result.job_id == plan.optimum.job_id else None
            # the optimum's job is the only job of its own dispatcher entry
            key, job_id = (plan.plan_id, result.job_id) if optimum is None else (optimum.key, 0)
            job = self.dispatcher.job(key, job_id)
            if job is None or result.candidate_id != (job.candidate_id if optimum is None else optimum.candidate_id):
                return Received(Intake.UNKNOWN_JOB)
            if result.worker not in job.handed_to:
                return Received(Intake.NOT_GIVEN)
            problem = self._check(result, plan.steps, job.point)
            if problem:
                self.dispatcher.reject(key, job_id, result.worker, f"{result.worker}: {problem}")
                return Received(Intake.MALFORMED, problem)
            if not self.dispatcher.complete(key, job_id):
                return Received(Intake.DUPLICATE)
            if optimum is None:
                plan.last_result_at = now
                plan.results[result.candidate_id] = result
            else:
                optimum.result = result
            done, total = self._progress(plan)
            received = Received(Intake.ACCEPTED if optimum is None else Intake.OPTIMUM, "", done, total,
                                now - plan.started)
            _, finished = self._settle(plan, now, tick=False)
        self._announce(finished)
        return received

    def on_scores(self, plan_id: str, scores: ScoresT, ranking: Ranking, now: float) -> bool:
        """The scorer's ranking of a plan. True when it completed the plan's candidates and the optimum's job
        is now queued (dispatch at once)."""
        with self._lock:
            plan = self._plans.get(plan_id)
            if plan is None:
                return False
            had_optimum = plan.optimum is not None
            new = ranking.scored - plan.scored
            if new:  # the scorer is making progress: its deadline counts from now
                plan.scored |= new
                plan.scorer_progress_at = now
            if not had_optimum and plan.verdict is None:  # the ranking that completes the plan is its answer
                plan.scores, plan.ranking = scores, ranking
            _, finished = self._settle(plan, now, tick=False)
            queued = not had_optimum and plan.optimum is not None
        self._announce(finished)
        return queued

    def cancel(self, plan_id: str, why: str) -> bool:
        """End a running plan now, CANCELLED (its caller cancelled it, or left: ``why``): no job of it is handed
        out any more, its pending jobs are withdrawn, and results that still arrive are ignored
        (:attr:`Intake.CANCELLED`). The verdict's reason says how many rollouts had run. A plan ranked already
        whose study runs keeps its verdict; its study ends CANCELLED instead (the answer is the ranking). False
        when the plan is not in flight or already ended (it keeps its verdict)."""
        with self._lock:
            plan = self._plans.get(plan_id)
            if plan is None:
                return False
            study = plan.study
            if plan.verdict is None:
                done, total = self.dispatcher.progress(plan_id)
                plan.verdict = Verdict(PlanVerdict.CANCELLED, f"cancelled ({why}) after {done} of {total} rollouts")
                self._drop_jobs(plan)
                finished = (plan.on_finish, plan.verdict)
            elif study is not None and study.verdict is None:
                study.verdict = Verdict(PlanVerdict.CANCELLED, f"study cancelled ({why}) after {len(study.results)} "
                                                               f"of {len(study.candidate_ids)} study rollouts")
                self.dispatcher.remove_plan(study.key)
                finished = (study.on_finish, study.verdict)
            else:
                return False
        self._announce(finished)
        return True

    # ------------------------------------------------------------------ studies
    def expect_study(self, plan_id: str, jobs: int) -> None:
        """The call will run up to ``jobs`` study jobs after its ranking: progress counts them from the start."""
        with self._lock:
            plan = self._plans.get(plan_id)
            if plan is not None:
                plan.study_expected = jobs

    def start_study(self, plan_id: str, candidate_ids: list[int], indices: np.ndarray, points: np.ndarray,
                    now: float, on_finish: Callable[[Verdict], None], steps: Sequence[int] = ()) -> None:
        """Queue a ranked plan's study jobs: job ``i`` at candidate ``candidate_ids[i]``, index ``indices[i]``
        (J, 2), incision ``points[i]`` (J, 3) in its job's base frame, m; ``steps[i]`` the steps of its feasible
        rollout (empty: the plan's). ``on_finish`` is called once: DONE when every job has its result, else the
        failure (:meth:`tick`). With no job, DONE at once."""
        if steps and len(steps) != len(candidate_ids):
            raise ValueError(f"plan {plan_id!r}: {len(steps)} step counts for {len(candidate_ids)} study jobs")
        finished = None
        with self._lock:
            plan = self._plans.get(plan_id)
            if plan is None:
                raise KeyError(f"plan {plan_id!r}: not in flight")
            if plan.study is not None:
                raise ValueError(f"plan {plan_id!r}: its study started already")
            plan.study = _Study(key=f"{plan_id}/study", first_job_id=len(plan.candidates) + 1,
                                candidate_ids=list(candidate_ids), on_finish=on_finish,
                                steps=[int(s) for s in steps])
            plan.study_expected = len(candidate_ids)
            if candidate_ids:
                self.dispatcher.add_plan(plan.study.key, np.asarray(points, dtype=float).reshape(-1, 3),
                                         np.asarray(indices).reshape(-1, 2), now)
            else:
                plan.study.verdict = Verdict(PlanVerdict.DONE)
                finished = (on_finish, plan.study.verdict)
        self._announce(finished)

    def study_results(self, plan_id: str) -> list[ResultT]:
        """The accepted result of every study job, in job order (call once the study is DONE)."""
        with self._lock:
            study = self._plans[plan_id].study
            if study is None or len(study.results) != len(study.candidate_ids):
                raise ValueError(f"plan {plan_id!r}: its study is not complete")
            return [study.results[i] for i in range(len(study.candidate_ids))]

    def nominal_results(self, plan_id: str) -> dict[int, ResultT]:
        """The accepted result of each candidate, by candidate id."""
        with self._lock:
            return dict(self._plans[plan_id].results)

    def _study_intake(self, result: ResultT, now: float) -> Received | None:
        """A result for a study job (None: not one: the plan has no study, or the job id is below its range)."""
        finished = None
        with self._lock:
            plan = self._plans.get(result.plan_id)
            study = None if plan is None else plan.study
            if plan is None or study is None or result.job_id < study.first_job_id:
                return None
            i = result.job_id - study.first_job_id
            job = self.dispatcher.job(study.key, i)
            if job is None or result.candidate_id != study.candidate_ids[i]:
                return Received(Intake.UNKNOWN_JOB)
            if result.worker not in job.handed_to:
                return Received(Intake.NOT_GIVEN)
            problem = self._check(result, study.steps[i] if study.steps else plan.steps, job.point)
            if problem:
                self.dispatcher.reject(study.key, i, result.worker, f"{result.worker}: {problem}")
                return Received(Intake.MALFORMED, problem)
            if not self.dispatcher.complete(study.key, i):
                return Received(Intake.DUPLICATE)
            study.results[i] = result
            done, total = self._progress(plan)
            received = Received(Intake.STUDY, "", done, total, now - plan.started)
            if study.verdict is None and len(study.results) == len(study.candidate_ids):
                study.verdict = Verdict(PlanVerdict.DONE)
                self.dispatcher.remove_plan(study.key)
                finished = (study.on_finish, study.verdict)
        self._announce(finished)
        return received

    def _study_verdict(self, plan: _PlanState[ResultT, ScoresT], study: _Study[ResultT], now: float) -> Verdict:
        """A running study's failure, by the plan's rules (max_attempts, no worker, plan_timeout_s), or RUNNING."""
        c = self.config
        exhausted = self.dispatcher.exhausted(study.key)
        if exhausted:
            job = exhausted[0]
            return Verdict(PlanVerdict.FAILED_ATTEMPTS, f"study job {study.first_job_id + job.job_id} (candidate "
                                                        f"{study.candidate_ids[job.job_id]}) failed {job.attempt} "
                                                        f"times (max_attempts); last: {job.problem}")
        silent = now - max(plan.started, self._last_worker_seen, self._resumed_at) > c.no_worker_timeout_s
        if silent and not self.dispatcher.live_workers(now):
            return Verdict(PlanVerdict.NO_WORKER, f"no simulator worker available for {c.no_worker_timeout_s:g} s")
        if now - plan.started > c.plan_timeout_s:
            return Verdict(PlanVerdict.TIMED_OUT, f"plan timed out after {c.plan_timeout_s:g} s")
        return Verdict(PlanVerdict.RUNNING)

    def _progress(self, plan: _PlanState[ResultT, ScoresT]) -> tuple[int, int]:
        """(done, total) jobs of a plan: its candidates, and its study jobs (expected until they start)."""
        if plan.study is None:
            done, total = self.dispatcher.progress(plan.plan_id)
            return done, total + plan.study_expected
        # the ranked plan's own jobs are out of the dispatcher: each candidate has its accepted result
        return len(plan.results) + len(plan.study.results), len(plan.candidates) + len(plan.study.candidate_ids)

    # ------------------------------------------------------------------ the policy
    def verdict(self, plan_id: str, now: float) -> Verdict:
        """What became of a plan at ``now`` (s, the clock of every other call): THE failure policy.

        Once ranked (the scorer's complete ranking and every candidate's result), the plan is DONE when no
        candidate is feasible; else when the optimum's re-run is in. Failing that,
        in this order: a job failed ``max_attempts`` times (FAILED_ATTEMPTS); no worker alive, and none heard
        of for ``no_worker_timeout_s`` since the plan started or the planner resumed from a pause (ticks more
        than PAUSE_S apart) (NO_WORKER); older than ``plan_timeout_s`` (TIMED_OUT). Once the optimum's job is
        out, each of these is OPTIMUM_LOST instead: the ranking stands. Before the ranking, with every candidate
        answered: the last result (or the last ranking that named a candidate not ranked before: the
        scorer's progress) older than RESEND_AFTER_S, and no re-send for as long, within ``scorer_timeout_s``:
        RESEND; beyond ``scorer_timeout_s``: SCORER_SILENT. Else RUNNING.
        """
        with self._lock:
            plan = self._plans.get(plan_id)
            if plan is None:
                raise KeyError(f"plan {plan_id!r}: not in flight")
            return plan.verdict if plan.verdict is not None else self._verdict(plan, now)

    def _verdict(self, plan: _PlanState[ResultT, ScoresT], now: float) -> Verdict:
        c = self.config
        optimum = plan.optimum
        if optimum is None and plan.ranking is not None and self._ranked(plan) \
                and not 0 <= plan.ranking.optimal_candidate_id < len(plan.candidates):
            return Verdict(PlanVerdict.DONE)  # no candidate is feasible: no optimum to re-run
        if optimum is not None and self._received(plan):
            return Verdict(PlanVerdict.DONE)
        exhausted = self.dispatcher.exhausted(plan.plan_id if optimum is None else optimum.key)
        silent = now - max(plan.started, self._last_worker_seen, self._resumed_at) > c.no_worker_timeout_s
        if exhausted:
            job = exhausted[0]
            candidate_id = job.candidate_id if optimum is None else optimum.candidate_id
            verdict = Verdict(PlanVerdict.FAILED_ATTEMPTS, f"candidate {candidate_id} {list(job.index)} failed "
                                                           f"{job.attempt} times (max_attempts); last: {job.problem}")
        elif silent and not self.dispatcher.live_workers(now):
            verdict = Verdict(PlanVerdict.NO_WORKER, f"no simulator worker available for "
                                                     f"{c.no_worker_timeout_s:g} s (start one with `simulator`)")
        elif now - plan.started > c.plan_timeout_s:
            verdict = Verdict(PlanVerdict.TIMED_OUT, f"plan timed out after {c.plan_timeout_s:g} s")
        elif optimum is not None:
            return Verdict(PlanVerdict.RUNNING)
        elif self.dispatcher.is_complete(plan.plan_id):
            quiet = now - max(plan.last_result_at, plan.scorer_progress_at)
            if quiet > c.scorer_timeout_s:
                return Verdict(PlanVerdict.SCORER_SILENT, f"the scorer did not rank the plan within "
                                                          f"{c.scorer_timeout_s:g} s of the last result or of "
                                                          f"its last progress (is `scorer` running?)")
            if quiet > self.RESEND_AFTER_S and now - plan.resent_at > self.RESEND_AFTER_S:
                return Verdict(PlanVerdict.RESEND)
            return Verdict(PlanVerdict.RUNNING)
        else:
            return Verdict(PlanVerdict.RUNNING)
        if optimum is not None:
            return Verdict(PlanVerdict.OPTIMUM_LOST, f"the optimum's trajectory was not received: {verdict.reason}")
        return verdict

    def tick(self, now: float) -> list[Resend[ResultT]]:
        """Apply the verdicts at ``now``: end the plans whose verdict is final (each ``on_finish`` is called),
        and return the results to send again to the scorer."""
        resends: list[Resend[ResultT]] = []
        finished = []
        with self._lock:
            self._clock(now, tick=True)
            for plan in list(self._plans.values()):
                study = plan.study
                if study is not None and study.verdict is None:
                    verdict = self._study_verdict(plan, study, now)
                    if verdict.kind.final:
                        study.verdict = verdict
                        self.dispatcher.remove_plan(study.key)
                        finished.append((study.on_finish, verdict))
                if plan.verdict is not None:
                    continue
                verdict, done = self._settle(plan, now, tick=True)
                if done is not None:
                    finished.append(done)
                elif verdict.kind is PlanVerdict.RESEND:
                    # none missing yet no complete ranking: a scorer that restarted lost what it had ranked
                    missing = sorted(set(plan.results) - plan.scored) or sorted(plan.results)
                    resends.append(Resend(plan.plan_id, missing, [plan.results[k] for k in missing]))
        for done in finished:
            self._announce(done)
        return resends

    # ------------------------------------------------------------------ internals (under self._lock)
    def _clock(self, now: float, tick: bool) -> None:
        """The timer ticks every 0.1 s: a tick, or a dispatch, more than PAUSE_S after the last tick is the
        planner resuming from a pause (stopped, starved), with the heartbeats that arrived meanwhile still
        queued. Whichever of the two comes first counts the workers' silence from now on, and takes the pause
        off their clocks (no worker is gone, no job re-assigned for it)."""
        if self._last_tick is not None and now - self._last_tick > self.PAUSE_S:
            self._resumed_at = now
            self.dispatcher.pause(self._last_tick, now)
            self._last_tick = now
        elif tick:
            self._last_tick = now

    def _ranked(self, plan: _PlanState[ResultT, ScoresT]) -> bool:
        return plan.ranking is not None and plan.ranking.complete and self.dispatcher.is_complete(plan.plan_id)

    def _received(self, plan: _PlanState[ResultT, ScoresT]) -> bool:
        optimum = plan.optimum
        return optimum is not None and optimum.result is not None

    def _settle(self, plan: _PlanState[ResultT, ScoresT], now: float, tick: bool
                ) -> tuple[Verdict, tuple[Callable[[Verdict], None], Verdict] | None]:
        """Queue the optimum's job once the plan is ranked, then judge it: a final verdict ends the plan (on
        an event only DONE does: failures are judged on the tick); RESEND marks the re-send (tick only)."""
        if plan.verdict is not None:  # ended already: a plan has one verdict
            return plan.verdict, None
        ranking = plan.ranking
        if plan.optimum is None and ranking is not None and self._ranked(plan) \
                and 0 <= ranking.optimal_candidate_id < len(plan.candidates):
            k = ranking.optimal_candidate_id
            key = f"{plan.plan_id}/optimum"
            ran_it = plan.results.get(k)  # the worker that ran the candidate: it may still hold its trajectory
            self.dispatcher.add_plan(key, plan.candidates.points[k:k + 1], plan.candidates.indices[k:k + 1], now,
                                     first=True, prefer=None if ran_it is None else ran_it.worker)
            plan.optimum = _Optimum(key=key, job_id=len(plan.candidates), candidate_id=k)
        verdict = self._verdict(plan, now)
        if verdict.kind.final and (tick or verdict.kind is PlanVerdict.DONE):
            plan.verdict = verdict
            self._drop_jobs(plan)
            return verdict, (plan.on_finish, verdict)
        if tick and verdict.kind is PlanVerdict.RESEND:
            plan.resent_at = now
        return verdict, None

    def _drop_jobs(self, plan: _PlanState[ResultT, ScoresT]) -> None:
        self.dispatcher.remove_plan(plan.plan_id)
        if plan.study is not None:
            self.dispatcher.remove_plan(plan.study.key)
        if plan.optimum is not None:
            self.dispatcher.remove_plan(plan.optimum.key)

    @staticmethod
    def _announce(finished: tuple[Callable[[Verdict], None], Verdict] | None) -> None:
        if finished is not None:  # outside the lock: the callback may wake the plan's caller
            on_finish, verdict = finished
            on_finish(verdict)


__all__ = [
    "Intake",
    "JobOrder",
    "PlanVerdict",
    "Ranking",
    "Received",
    "Resend",
    "RolloutReply",
    "Session",
    "SessionConfig",
    "Slots",
    "Verdict",
]
