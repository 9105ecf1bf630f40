"""The planner's job book: load balancing, re-assignment on worker loss, lost jobs, malformed results."""

from __future__ import annotations

import numpy as np
import pytest

from incision_planner.ros.dispatch import Dispatcher


def book(candidates: int = 5, **kwargs) -> Dispatcher:
    d = Dispatcher(**kwargs)
    d.add_plan("p", np.zeros((candidates, 3)), np.zeros((candidates, 2), dtype=int), now=0.0)
    return d


def test_no_worker_no_assignment_and_each_worker_holds_at_most_max_outstanding() -> None:
    d = book(5, max_outstanding=2)
    assert d.assign(0.0) == []
    d.heartbeat("a", 0.0)
    d.heartbeat("b", 0.0)
    first = d.assign(0.1)
    assert sorted(j.worker for j in first) == ["a", "a", "b", "b"]
    assert [j.job_id for j in first] == [0, 1, 2, 3]
    assert d.assign(0.2) == []  # everyone is full
    assert d.complete("p", first[0].job_id)
    nxt = d.assign(0.3)
    assert [(j.job_id, j.worker) for j in nxt] == [(4, first[0].worker)]


def test_jobs_of_a_silent_worker_go_to_another() -> None:
    d = book(2, max_outstanding=1, worker_timeout_s=1.0)
    d.heartbeat("a", 0.0)
    d.heartbeat("b", 0.0)
    jobs = {j.worker: j for j in d.assign(0.0)}
    d.heartbeat("b", 1.5)  # a went silent
    d.complete("p", jobs["b"].job_id)
    again = d.assign(1.6)
    assert [(j.job_id, j.worker, j.attempt) for j in again] == [(jobs["a"].job_id, "b", 1)]
    assert d.live_workers(1.6) == ["b"]


def test_a_job_held_by_an_idle_worker_was_lost_and_is_resent() -> None:
    d = book(1, max_outstanding=1, idle_grace_s=2.0)
    d.heartbeat("a", 0.0, idle=True)
    (job,) = d.assign(0.0)
    d.heartbeat("a", 1.0, idle=True)
    assert d.assign(1.0) == []  # within the grace period: the job may still be in flight
    d.heartbeat("a", 2.5, idle=True)
    (again,) = d.assign(2.5)
    assert again.job_id == job.job_id and again.attempt == 1
    d.heartbeat("a", 2.6, idle=False)
    d.heartbeat("a", 9.0, idle=False)  # busy: no re-send however long it takes
    assert d.assign(9.0) == []


def test_rejected_results_are_rerun_and_duplicates_ignored() -> None:
    d = book(1)
    d.heartbeat("a", 0.0)
    (job,) = d.assign(0.0)
    d.reject("p", job.job_id)
    (again,) = d.assign(0.1)
    assert again.job_id == job.job_id and again.attempt == 1
    assert d.complete("p", job.job_id)
    assert not d.complete("p", job.job_id)  # a late duplicate
    assert d.is_complete("p") and d.progress("p") == (1, 1)


def test_job_timeout_and_plan_bookkeeping() -> None:
    d = book(1, job_timeout_s=5.0)
    d.heartbeat("a", 0.0)
    d.assign(0.0)
    d.heartbeat("a", 6.0)
    (again,) = d.assign(6.0)
    assert again.attempt == 1
    with pytest.raises(ValueError, match="already in flight"):
        d.add_plan("p", np.zeros((1, 3)), np.zeros((1, 2), dtype=int), now=0.0)
    d.remove_plan("p")
    assert d.progress("p") == (0, 0) and not d.is_complete("p")
    with pytest.raises(ValueError, match="max_outstanding"):
        Dispatcher(max_outstanding=0)
