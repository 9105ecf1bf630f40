"""Which worker runs which candidate: the planner's job book (no ROS in here, so it is unit-testable).

Plans share the workers round robin (a plan added with ``first`` goes to the front); each live worker holds at
most ``max_outstanding`` jobs and gets the next pending one when it has room (pull-style). A job whose worker went
silent, that is out longer than ``job_timeout_s``, or whose worker reports itself idle well after it was sent,
goes back to the queue with ``attempt + 1``, preferably to a worker it has not failed on; after ``max_attempts``
runs :meth:`Dispatcher.exhausted` names it. The first valid result per candidate wins; later duplicates are
ignored. The policy in full: ``doc/design.md`` (The plan's life cycle).
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Job:
    """One candidate of one plan. point : (3,) base frame."""

    plan_id: str
    job_id: int
    candidate_id: int
    index: tuple[int, int]
    point: np.ndarray
    attempt: int = 0
    worker: str | None = None
    assigned_at: float = 0.0
    failed_on: set[str] = field(default_factory=set)  # workers whose run of this job failed or was lost
    handed_to: set[str] = field(default_factory=set)  # every worker it was given: the only ones whose result counts
    problem: str = ""  # why the last run failed


@dataclass
class _Plan:
    jobs: dict[int, Job]
    pending: deque[int]
    done: set[int] = field(default_factory=set)
    created_at: float = 0.0
    prefer: str | None = None  # the worker its jobs go to while it is live and has room


class Dispatcher:
    """Thread-safe job book for all plans in flight.

    Parameters
    ----------
    max_outstanding : jobs a worker may hold at once (>= 1; 2 hides the round trip between jobs).
    worker_timeout_s : a worker whose last heartbeat is older than this is considered gone.
    job_timeout_s : a job out longer than this is re-assigned (<= 0 disables).
    idle_grace_s : a job held by a worker that has reported itself idle for this long never reached it.
    max_attempts : runs of a job before it is given up (<= 0: never).
    """

    def __init__(self, max_outstanding: int = 2, worker_timeout_s: float = 3.0, job_timeout_s: float = 0.0,
                 idle_grace_s: float = 2.0, max_attempts: int = 0) -> None:
        if max_outstanding < 1:
            raise ValueError(f"max_outstanding: must be >= 1, got {max_outstanding}")
        self.max_outstanding = max_outstanding
        self.max_attempts = max_attempts
        self.worker_timeout_s = worker_timeout_s
        self.job_timeout_s = job_timeout_s
        self.idle_grace_s = idle_grace_s
        self._idle_since: dict[str, float] = {}
        self._plans: dict[str, _Plan] = {}
        self._heartbeats: dict[str, float] = {}
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ workers
    def heartbeat(self, worker: str, now: float, idle: bool = False) -> None:
        """A worker is alive; ``idle`` when it has no job running or queued."""
        with self._lock:
            self._heartbeats[worker] = now
            if idle:
                self._idle_since.setdefault(worker, now)
            else:
                self._idle_since.pop(worker, None)

    def pause(self, since: float, until: float) -> None:
        """The planner itself did not run from ``since`` to ``until`` (s): heartbeats queued meanwhile are not
        read yet, so the pause counts as no time: every heartbeat, idle report and hand-out up to ``since`` moves
        ``until - since`` later (no worker is declared gone and no job re-assigned for it)."""
        by = until - since
        with self._lock:
            for clock in (self._heartbeats, self._idle_since):
                for worker, t in clock.items():
                    clock[worker] = t + by if t <= since else t
            for plan in self._plans.values():
                for job in plan.jobs.values():
                    if job.worker is not None and job.assigned_at <= since:
                        job.assigned_at += by

    def heartbeats(self) -> dict[str, float]:
        """Every worker heard of -> the time of its last heartbeat (the clock of :meth:`heartbeat`)."""
        with self._lock:
            return dict(self._heartbeats)

    def live_workers(self, now: float) -> list[str]:
        with self._lock:
            return self._live(now)

    def _live(self, now: float) -> list[str]:
        return sorted(w for w, seen in self._heartbeats.items() if now - seen <= self.worker_timeout_s)

    # ------------------------------------------------------------------ plans
    def add_plan(self, plan_id: str, points: np.ndarray, indices: np.ndarray, now: float,
                 first: bool = False, prefer: str | None = None) -> None:
        """Queue one job per candidate; points (K, 3), indices (K, 2).

        ``first``: its jobs go out before those of the plans already queued (the last job of a plan, such as
        the optimum's re-run, should not wait behind every job of the plans that came after it).
        ``prefer``: a worker that should take its jobs when it is live and has room, else the usual choice
        (the optimum's re-run goes to the worker that ran the candidate: it may still hold the trajectory).
        """
        with self._lock:
            if plan_id in self._plans:
                raise ValueError(f"plan_id: {plan_id!r} already in flight")
            jobs = {
                k: Job(plan_id, k, k, (int(indices[k][0]), int(indices[k][1])), np.asarray(points[k], dtype=float))
                for k in range(len(points))
            }
            self._plans[plan_id] = _Plan(jobs=jobs, pending=deque(jobs), created_at=now, prefer=prefer)
            if first:  # assign() serves plans in the dict's order (and moves each served plan to its end)
                self._plans = {plan_id: self._plans.pop(plan_id), **self._plans}

    def remove_plan(self, plan_id: str) -> None:
        with self._lock:
            self._plans.pop(plan_id, None)

    def job(self, plan_id: str, job_id: int) -> Job | None:
        with self._lock:
            plan = self._plans.get(plan_id)
            return None if plan is None else plan.jobs.get(job_id)

    def progress(self, plan_id: str) -> tuple[int, int]:
        """(done, total) of a plan; (0, 0) if unknown."""
        with self._lock:
            plan = self._plans.get(plan_id)
            return (0, 0) if plan is None else (len(plan.done), len(plan.jobs))

    def is_complete(self, plan_id: str) -> bool:
        done, total = self.progress(plan_id)
        return total > 0 and done == total

    # ------------------------------------------------------------------ scheduling
    def assign(self, now: float) -> list[Job]:
        """Give pending jobs to live workers with room; returns the new assignments (to publish)."""
        with self._lock:
            self._expire(now)
            live = self._live(now)
            if not live:
                return []
            load = {w: 0 for w in live}
            for plan in self._plans.values():
                for job in plan.jobs.values():
                    if job.worker in load and job.job_id not in plan.done:
                        load[job.worker] += 1
            assigned: list[Job] = []
            blocked: set[str] = set()  # plans with no job a worker with room may take now
            while any(load[w] < self.max_outstanding for w in live):
                plan_id = next((p for p, plan in self._plans.items() if plan.pending and p not in blocked), None)
                if plan_id is None:
                    break
                taken = self._take(self._plans[plan_id], live, load)
                if taken is None:
                    blocked.add(plan_id)
                    continue
                taken.assigned_at = now
                assigned.append(taken)
                self._plans[plan_id] = self._plans.pop(plan_id)  # served: to the back of the line
            return assigned

    def _take(self, plan: _Plan, live: list[str], load: dict[str, int]) -> Job | None:
        """The plan's next pending job, given to the least loaded worker with room it has not failed on (if
        any live worker has not); jobs that must wait for such a worker keep their place in the queue."""
        waiting: list[int] = []
        taken: Job | None = None
        while plan.pending and taken is None:
            job = plan.jobs[plan.pending.popleft()]
            if self._given_up(job):
                continue
            room = [w for w in live if load[w] < self.max_outstanding]
            if any(w not in job.failed_on for w in live):
                room = [w for w in room if w not in job.failed_on]
            if not room:
                waiting.append(job.job_id)
                continue
            job.worker = plan.prefer if plan.prefer in room else min(room, key=lambda w: (load[w], w))
            job.handed_to.add(job.worker)
            load[job.worker] += 1
            taken = job
        plan.pending.extendleft(reversed(waiting))
        return taken

    def _given_up(self, job: Job) -> bool:
        return self.max_attempts > 0 and job.attempt >= self.max_attempts

    def exhausted(self, plan_id: str) -> list[Job]:
        """Jobs of a plan that failed ``max_attempts`` times and will not be run again."""
        with self._lock:
            plan = self._plans.get(plan_id)
            if plan is None:
                return []
            return [j for j in plan.jobs.values() if j.job_id not in plan.done and self._given_up(j)]

    def _expire(self, now: float) -> None:
        live = set(self._live(now))
        for plan in self._plans.values():
            for job in plan.jobs.values():
                if job.worker is None or job.job_id in plan.done:
                    continue
                timed_out = self.job_timeout_s > 0 and now - job.assigned_at > self.job_timeout_s
                idle_since = self._idle_since.get(job.worker)
                lost = idle_since is not None and now - max(idle_since, job.assigned_at) > self.idle_grace_s
                if job.worker not in live or timed_out or lost:
                    why = ("stopped sending heartbeats" if job.worker not in live else
                           f"held it longer than job_timeout_s = {self.job_timeout_s:g} s" if timed_out else
                           "never received it")
                    self._requeue(plan, job, job.worker, f"worker {job.worker} {why}")

    @staticmethod
    def _requeue(plan: _Plan, job: Job, worker: str, problem: str) -> None:
        job.failed_on.add(worker)
        job.problem = problem
        job.worker = None
        job.attempt += 1
        plan.pending.appendleft(job.job_id)

    def reject(self, plan_id: str, job_id: int, worker: str | None = None, problem: str = "") -> None:
        """A malformed (or failed) result from ``worker``: run the job again, on another worker if one is live."""
        with self._lock:
            plan = self._plans.get(plan_id)
            if plan is None or job_id not in plan.jobs or job_id in plan.done:
                return
            job = plan.jobs[job_id]
            if job.worker is not None and (worker is None or worker == job.worker):
                self._requeue(plan, job, job.worker, problem or f"malformed result from {job.worker}")

    def complete(self, plan_id: str, job_id: int) -> bool:
        """Mark a job done; False if it was already done (a duplicate) or is unknown."""
        with self._lock:
            plan = self._plans.get(plan_id)
            if plan is None or job_id not in plan.jobs or job_id in plan.done:
                return False
            plan.done.add(job_id)
            if job_id in plan.pending:
                plan.pending.remove(job_id)
            return True
