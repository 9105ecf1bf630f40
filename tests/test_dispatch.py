"""The planner's job book: load balancing, re-assignment on worker loss, lost jobs, malformed results."""

from __future__ import annotations

import numpy as np
import pytest

from incision_planner.planning.dispatch import Dispatcher
from incision_planner.planning.handouts import Handouts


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


def test_a_job_that_failed_on_a_worker_goes_to_another_one() -> None:
    """A worker that answers malformed results at once always has room: without the preference it would get
    the job again and again."""
    d = book(1, max_outstanding=1)
    d.heartbeat("bad", 0.0)
    d.heartbeat("good", 0.0)
    (job,) = d.assign(0.0)
    assert job.worker == "bad"
    d.reject("p", job.job_id, "bad", "k_c: 3 values for steps_done = 200")
    d.heartbeat("good", 0.05, idle=False)
    assert d.assign(0.1)[0].worker == "good"
    assert d.exhausted("p") == []


def test_a_job_waits_for_the_worker_it_has_not_failed_on_and_others_go_meanwhile() -> None:
    d = book(3, max_outstanding=1)
    d.heartbeat("a", 0.0)
    d.heartbeat("b", 0.0)
    first = {j.job_id: j.worker for j in d.assign(0.0)}
    assert first == {0: "a", 1: "b"}
    d.reject("p", 0, "a")  # job 0 failed on a; b is busy with job 1
    assert [(j.job_id, j.worker) for j in d.assign(0.1)] == [(2, "a")]  # job 0 waits for b, job 2 goes to a
    d.complete("p", 1)
    assert [(j.job_id, j.worker) for j in d.assign(0.2)] == [(0, "b")]


def test_a_late_malformed_result_of_a_previous_holder_does_not_requeue() -> None:
    d = book(1, max_outstanding=1)
    d.heartbeat("a", 0.0)
    d.heartbeat("b", 0.0)
    (job,) = d.assign(0.0)
    first = job.worker
    d.reject("p", job.job_id, first)
    (again,) = d.assign(0.1)
    assert again.worker != first
    d.reject("p", job.job_id, first)  # a second bad answer of the first holder: the new run goes on
    assert d.job("p", job.job_id).worker == again.worker and d.job("p", job.job_id).attempt == 1


def test_after_max_attempts_a_job_is_given_up() -> None:
    d = book(2, max_outstanding=2, max_attempts=3)
    d.heartbeat("a", 0.0)
    for attempt in range(3):
        jobs = [j for j in d.assign(0.1 * attempt) if j.job_id == 0]
        assert len(jobs) == 1 and jobs[0].attempt == attempt
        d.reject("p", 0, "a", f"rollout failed ({attempt})")
    assert d.assign(1.0) == []
    (given_up,) = d.exhausted("p")
    assert given_up.job_id == 0 and given_up.attempt == 3 and given_up.problem == "rollout failed (2)"


def test_a_plan_added_first_is_served_before_the_plans_already_queued() -> None:
    d = book(3, max_outstanding=1)
    d.add_plan("urgent", np.ones((1, 3)), np.zeros((1, 2), dtype=int), now=0.0, first=True)
    d.heartbeat("a", 0.0)
    (job,) = d.assign(0.0)
    assert (job.plan_id, job.job_id) == ("urgent", 0)
    assert d.complete("urgent", 0)
    # then the plans in their order of arrival again
    assert [(j.plan_id, j.job_id) for j in d.assign(0.1)] == [("p", 0)]


def test_defect4_plans_share_the_workers_round_robin() -> None:
    """Issue 13 defect 4 (fair sharing): a small plan that arrives behind a large one is not held up behind all
    of its jobs. One worker holding one job at a time: the plans alternate, job after job."""
    d = book(100, max_outstanding=1)
    d.add_plan("small", np.ones((2, 3)), np.zeros((2, 2), dtype=int), now=0.0)
    d.heartbeat("a", 0.0)
    served = []
    for k in range(6):
        (job,) = d.assign(0.1 * k)
        served.append((job.plan_id, job.job_id))
        assert d.complete(job.plan_id, job.job_id)
    assert served == [("p", 0), ("small", 0), ("p", 1), ("small", 1), ("p", 2), ("p", 3)]


def test_one_assignment_round_shares_the_room_between_plans() -> None:
    d = book(10, max_outstanding=2)
    d.add_plan("q", np.ones((10, 3)), np.zeros((10, 2), dtype=int), now=0.0)
    d.heartbeat("a", 0.0)
    d.heartbeat("b", 0.0)
    assert sorted((j.plan_id, j.job_id) for j in d.assign(0.0)) == [("p", 0), ("p", 1), ("q", 0), ("q", 1)]


def test_handouts_name_the_workers_a_candidates_job_went_to() -> None:
    """The scorer's view of the jobs topic (issue 14): a result counts only from a worker its job went to."""
    book = Handouts(keep_plans=2)
    assert book.given("p", 0, "w") is None  # no job heard of: the caller waits
    book.hand("p", 0, "w")
    book.hand("p", 0, "v")  # re-assigned: both may answer
    assert book.given("p", 0, "w") and book.given("p", 0, "v")
    assert book.given("p", 0, "impostor") is False and book.given("p", 1, "w") is None
    book.hand("q", 0, "w")
    book.hand("r", 0, "w")  # the third plan: the least recently handed out is dropped
    assert book.given("p", 0, "w") is None and book.given("q", 0, "w")
    with pytest.raises(ValueError, match="keep_plans"):
        Handouts(0)


def test_a_plan_that_prefers_a_worker_goes_to_it_while_it_is_live_with_room() -> None:
    d = Dispatcher(max_outstanding=1, worker_timeout_s=1.0)
    for w in ("a", "b"):
        d.heartbeat(w, 0.0)
    # "a" sorts first and would be the least-loaded choice: the preference must pick "b"
    d.add_plan("opt", np.zeros((1, 3)), np.zeros((1, 2), dtype=int), now=0.0, prefer="b")
    assert [(j.plan_id, j.worker) for j in d.assign(0.1)] == [("opt", "b")]
    # the preferred worker is full: the job goes to the other one rather than wait
    d.add_plan("busy", np.zeros((1, 3)), np.zeros((1, 2), dtype=int), now=0.2, prefer="b")
    assert [(j.plan_id, j.worker) for j in d.assign(0.3)] == [("busy", "a")]
    # the preferred worker is gone: the usual choice
    d.heartbeat("a", 2.0)
    d.complete("opt", 0)
    d.complete("busy", 0)
    d.add_plan("gone", np.zeros((1, 3)), np.zeros((1, 2), dtype=int), now=2.0, prefer="b")
    assert [(j.plan_id, j.worker) for j in d.assign(2.1)] == [("gone", "a")]
