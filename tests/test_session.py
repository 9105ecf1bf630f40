"""A plan's life cycle without ROS (planning.session): slots, jobs, results, the optimum's re-run, and every
verdict of the failure policy, on hand-made clocks (times in s)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest

from incision_planner.core.model import Candidates
from incision_planner.planning.session import (
    Intake,
    JobOrder,
    PlanVerdict,
    Ranking,
    Session,
    SessionConfig,
    Slots,
    Verdict,
)

CONFIG = SessionConfig(max_plans=2, max_outstanding=2, max_attempts=3, worker_timeout_s=3.0, job_timeout_s=0.0,
                       no_worker_timeout_s=10.0, scorer_timeout_s=10.0, plan_timeout_s=100.0)
STEPS = 50


@dataclass(frozen=True)
class Result:
    """A worker's result as the session reads it; ``ok`` False makes it malformed."""

    plan_id: str
    job_id: int
    candidate_id: int
    worker: str
    ok: bool = True


def check(result: Result, steps: int, point: np.ndarray) -> str:
    assert steps == STEPS and point.shape == (3,)
    return "" if result.ok else "k_c: 3 values for steps_done = 50"


def reply(order: JobOrder, ok: bool = True, worker: str | None = None) -> Result:
    return Result(order.plan_id, order.job_id, order.candidate_id, worker or order.worker, ok)


class Plan:
    """A session with one plan of ``k`` candidates (points 1 cm apart along x), and what became of it."""

    def __init__(self, k: int = 3, plan_id: str = "p", session: Session | None = None, now: float = 0.0,
                 **config: float) -> None:
        self.session: Session[Result, str] = session or Session(replace(CONFIG, **config), check)
        self.plan_id = plan_id
        self.candidates = Candidates.from_points(np.array([[0.01 * i, 0.0, 0.0] for i in range(k)]))
        self.verdicts: list[Verdict] = []
        self.session.start(plan_id, self.candidates, STEPS, now, self.verdicts.append, notes=("a note",))

    def ranking(self, complete: bool = True, optimal: int = 1, scored: range | None = None) -> Ranking:
        ids = range(len(self.candidates)) if scored is None else scored
        return Ranking(complete=complete, scored=frozenset(ids), optimal_candidate_id=optimal)

    def run_candidates(self, now: float, worker: str = "w") -> list[JobOrder]:
        """Every candidate's job handed to ``worker`` and answered at ``now``."""
        orders: list[JobOrder] = []
        self.session.heartbeat(worker, now, idle=True)
        while len(orders) < len(self.candidates):
            batch = self.session.dispatch(now)
            assert batch, "jobs left but none handed out"
            for order in batch:
                assert self.session.on_result(reply(order), now).intake is Intake.ACCEPTED
            orders += batch
        return orders

    def optimum_order(self, now: float) -> JobOrder:
        (order,) = self.session.dispatch(now)
        assert order.optimum
        return order


# ---------------------------------------------------------------------------------------------- slots
def test_slots_are_taken_first_come_first_served() -> None:
    slots = Slots(2)
    granted: list[str] = []
    assert slots.acquire(lambda: granted.append("a")) == 0
    assert slots.acquire(lambda: granted.append("b")) == 0
    assert slots.acquire(lambda: granted.append("c")) == 1
    assert slots.acquire(lambda: granted.append("d")) == 2
    assert (slots.running, slots.waiting) == (2, 2)
    slots.release()
    assert granted == ["c"]  # handed over: still two running
    slots.release()
    slots.release()
    assert granted == ["c", "d"] and (slots.running, slots.waiting) == (1, 0)
    # one slot is free and nobody waits: granted at once
    assert slots.acquire(lambda: granted.append("e")) == 0
    with pytest.raises(ValueError, match="max_plans"):
        Slots(0)


def test_the_config_names_a_bad_setting() -> None:
    with pytest.raises(ValueError, match="no_worker_timeout_s: must be positive"):
        replace(CONFIG, no_worker_timeout_s=0.0)
    with pytest.raises(ValueError, match="job_timeout_s: must be >= 0"):
        replace(CONFIG, job_timeout_s=-1.0)
    with pytest.raises(ValueError, match="max_attempts"):
        replace(CONFIG, max_attempts=-1)


# ---------------------------------------------------------------------------------------------- results
def test_the_first_valid_result_counts_duplicates_and_strangers_do_not() -> None:
    plan = Plan(k=2)
    s = plan.session
    s.heartbeat("w", 0.0, idle=True)
    first, second = s.dispatch(0.0)
    assert (first.job_id, first.candidate_id, first.worker, first.optimum) == (0, 0, "w", False)
    np.testing.assert_array_equal(first.point, plan.candidates.points[0])
    got = s.on_result(reply(first), 1.0)
    assert (got.intake, got.done, got.total, got.elapsed_s) == (Intake.ACCEPTED, 1, 2, 1.0)
    assert s.on_result(reply(first), 1.1).intake is Intake.DUPLICATE
    assert s.on_result(replace(reply(second), candidate_id=0), 1.2).intake is Intake.UNKNOWN_JOB
    assert s.on_result(replace(reply(second), job_id=7), 1.2).intake is Intake.UNKNOWN_JOB
    assert s.on_result(replace(reply(second), plan_id="other"), 1.2).intake is Intake.NOT_OURS
    assert s.on_result(reply(second), 1.3).done == 2


def test_a_malformed_result_is_rerun_on_another_worker() -> None:
    plan = Plan(k=1)
    s = plan.session
    s.heartbeat("bad", 0.0, idle=True)
    s.heartbeat("good", 0.0, idle=True)
    (order,) = s.dispatch(0.0)
    assert order.worker == "bad"  # equal load: by name
    got = s.on_result(reply(order, ok=False), 0.1)
    assert got.intake is Intake.MALFORMED and got.problem.startswith("k_c")
    (again,) = s.dispatch(0.2)
    assert (again.job_id, again.worker, again.attempt) == (order.job_id, "good", 1)


# ---------------------------------------------------------------------------------------------- verdicts
def test_running_then_done_once_the_optimum_is_in() -> None:
    plan = Plan(k=3)
    s = plan.session
    assert s.verdict("p", 0.0) == Verdict(PlanVerdict.RUNNING)
    plan.run_candidates(1.0)
    assert s.verdict("p", 1.0).kind is PlanVerdict.RUNNING  # every result in, no ranking yet
    assert s.on_scores("p", "ranking", plan.ranking(optimal=2), 1.5)  # the optimum's job is queued
    order = plan.optimum_order(1.5)
    # the optimal candidate's id (the scorer has its result: it ignores this one), a job id of its own
    assert (order.plan_id, order.candidate_id, order.job_id) == ("p", 2, 3)
    np.testing.assert_array_equal(order.point, plan.candidates.points[2])
    assert plan.verdicts == [] and s.verdict("p", 1.6).kind is PlanVerdict.RUNNING  # the re-run is out
    got = s.on_result(reply(order), 1.7)
    assert got.intake is Intake.OPTIMUM and (got.done, got.total) == (3, 3)
    # Done with the re-run's result: its worker published the trajectory before it (the planner never takes the
    # joint states: through rclpy's executor they would cost the answer seconds).
    assert plan.verdicts == [Verdict(PlanVerdict.DONE)]
    assert s.verdict("p", 99.0) == Verdict(PlanVerdict.DONE)
    assert s.scores("p") == "ranking" and s.notes("p") == ["a note"]
    s.on_scores("p", "re-scored", plan.ranking(optimal=0), 2.0)  # later rankings do not change the answer
    assert s.scores("p") == "ranking"
    assert s.tick(500.0) == [] and len(plan.verdicts) == 1  # final once: no timeout after the end
    s.remove("p")
    assert s.on_result(reply(order), 2.0).intake is Intake.NOT_OURS


def test_done_at_once_when_no_candidate_is_feasible() -> None:
    plan = Plan(k=2)
    plan.run_candidates(1.0)
    assert not plan.session.on_scores("p", "none feasible", plan.ranking(optimal=-1), 1.1)
    assert plan.verdicts == [Verdict(PlanVerdict.DONE)]
    assert plan.session.dispatch(1.2) == []


def test_the_ranking_waits_for_the_planners_own_results() -> None:
    """The scorer may rank every candidate before the planner has accepted the last result itself."""
    plan = Plan(k=2)
    s = plan.session
    s.heartbeat("w", 0.0, idle=True)
    first, second = s.dispatch(0.0)
    s.on_result(reply(first), 1.0)
    assert not s.on_scores("p", "complete", plan.ranking(), 1.1)
    assert s.dispatch(1.1) == []
    s.on_result(reply(second), 1.2)
    assert plan.optimum_order(1.2).candidate_id == 1


def test_failed_attempts() -> None:
    plan = Plan(k=2, max_attempts=2)
    s = plan.session
    s.heartbeat("w", 0.0, idle=True)
    for attempt in range(2):
        bad = next(o for o in s.dispatch(0.1 * attempt) if o.job_id == 1)
        assert bad.attempt == attempt
        s.on_result(reply(bad, ok=False), 0.1 * attempt)
    assert s.tick(0.5) == []
    assert plan.verdicts == [Verdict(PlanVerdict.FAILED_ATTEMPTS, "candidate 1 [-1, -1] failed 2 times "
                                     "(max_attempts); last: w: k_c: 3 values for steps_done = 50")]
    assert s.dispatch(0.6) == []  # its jobs are gone


def test_no_worker() -> None:
    plan = Plan(k=1, now=100.0)
    s = plan.session
    s.tick(110.0)
    assert plan.verdicts == []  # 10 s: not beyond no_worker_timeout_s
    s.tick(110.5)
    assert plan.verdicts == [Verdict(PlanVerdict.NO_WORKER, "no simulator worker available for 10 s (start one "
                                                            "with `simulator`)")]


def test_a_worker_heard_of_recently_keeps_the_plan_waiting() -> None:
    plan = Plan(k=1, now=0.0)
    s = plan.session
    s.heartbeat("w", 5.0, idle=False)  # live until 8 s, heard of until 15 s
    for t in (14.0, 14.5, 15.0):  # ticks less than PAUSE_S apart: the planner itself was running
        s.tick(t)
    assert plan.verdicts == []
    s.tick(15.5)
    assert plan.verdicts[0].kind is PlanVerdict.NO_WORKER


def test_timed_out() -> None:
    plan = Plan(k=1, plan_timeout_s=30.0)
    s = plan.session
    for t in range(0, 31, 2):
        s.heartbeat("w", float(t), idle=False)
        s.tick(float(t))
    assert plan.verdicts == []
    s.heartbeat("w", 31.0, idle=False)
    s.tick(31.0)
    assert plan.verdicts == [Verdict(PlanVerdict.TIMED_OUT, "plan timed out after 30 s")]


def test_resend_then_scorer_silent() -> None:
    plan = Plan(k=3)
    s = plan.session
    plan.run_candidates(1.0)
    s.on_scores("p", "partial", plan.ranking(complete=False, scored=range(1)), 1.0)
    for t in (1.5, 3.0):  # answered 2 s ago or less: the scorer may still be on it
        s.heartbeat("w", t, idle=True)
        assert s.verdict("p", t).kind is PlanVerdict.RUNNING and s.tick(t) == []
    s.heartbeat("w", 3.5, idle=True)
    assert s.verdict("p", 3.5) == Verdict(PlanVerdict.RESEND)
    (resend,) = s.tick(3.5)
    assert resend.plan_id == "p" and resend.candidate_ids == [1, 2]
    assert [r.candidate_id for r in resend.results] == [1, 2]
    s.heartbeat("w", 5.0, idle=True)
    assert s.tick(5.0) == []  # re-sent 1.5 s ago
    s.heartbeat("w", 6.0, idle=True)
    assert [r.candidate_ids for r in s.tick(6.0)] == [[1, 2]]
    for t in (9.0, 11.0):
        s.heartbeat("w", t, idle=True)
        s.tick(t)
    assert plan.verdicts == []  # 10 s after the last result: not beyond scorer_timeout_s
    s.heartbeat("w", 11.5, idle=True)
    s.tick(11.5)
    assert plan.verdicts == [Verdict(PlanVerdict.SCORER_SILENT, "the scorer did not rank the plan within 10 s "
                                                                "of the last result or of its last progress (is "
                                                                "`scorer` running?)")]


def test_the_scorers_progress_resets_its_deadline() -> None:
    """Interim rankings that name candidates not ranked before keep a plan whose results are all in running past
    scorer_timeout_s (10 s) after the last result; once they name nothing new, the deadline runs from the last
    one that did."""
    plan = Plan(k=3)
    s = plan.session
    plan.run_candidates(1.0)
    s.on_scores("p", "first", plan.ranking(complete=False, scored=range(0, 1)), 1.0)
    s.on_scores("p", "second", plan.ranking(complete=False, scored=range(1, 2)), 9.0)  # progress at 9 s
    s.on_scores("p", "again", plan.ranking(complete=False, scored=range(0, 2)), 15.0)  # nothing new
    for t in (12.0, 15.0, 19.0):  # within 10 s of 9 s
        s.heartbeat("w", t, idle=True)
        s.tick(t)
    assert plan.verdicts == []
    s.heartbeat("w", 19.5, idle=True)
    s.tick(19.5)
    assert [v.kind for v in plan.verdicts] == [PlanVerdict.SCORER_SILENT]


def test_a_resend_sends_what_no_ranking_named_or_everything() -> None:
    """Interim rankings name {0} then {1}: the re-send is candidate 2 alone; once every candidate was named and
    still no complete ranking came (a scorer that restarted), every result is sent again."""
    plan = Plan(k=3)
    s = plan.session
    plan.run_candidates(1.0)
    s.on_scores("p", "a", plan.ranking(complete=False, scored=range(0, 1)), 1.0)
    s.on_scores("p", "b", plan.ranking(complete=False, scored=range(1, 2)), 1.0)
    s.heartbeat("w", 3.5, idle=True)
    assert [r.candidate_ids for r in s.tick(3.5)] == [[2]]
    s.on_scores("p", "c", plan.ranking(complete=False, scored=range(2, 3)), 3.5)
    s.heartbeat("w", 6.0, idle=True)
    assert [r.candidate_ids for r in s.tick(6.0)] == [[0, 1, 2]]


@pytest.mark.parametrize("failure", ["attempts", "no_worker", "timeout"])
def test_the_optimums_failures_lose_the_trajectory_not_the_ranking(failure: str) -> None:
    plan = Plan(k=2, max_attempts=1, plan_timeout_s=50.0)
    s = plan.session
    plan.run_candidates(1.0)
    s.on_scores("p", "ranking", plan.ranking(optimal=1), 1.0)
    order = plan.optimum_order(1.0)
    if failure == "attempts":
        s.on_result(reply(order, ok=False), 1.5)
        s.tick(1.5)
        why = "candidate 1 [-1, -1] failed 1 times (max_attempts); last: w: k_c: 3 values for steps_done = 50"
    elif failure == "no_worker":
        s.tick(11.5)
        why = "no simulator worker available for 10 s (start one with `simulator`)"
    else:
        s.heartbeat("w", 50.5, idle=False)
        s.tick(50.5)
        why = "plan timed out after 50 s"
    assert plan.verdicts == [Verdict(PlanVerdict.OPTIMUM_LOST, f"the optimum's trajectory was not received: {why}")]


def test_the_optimums_job_goes_to_the_worker_that_ran_the_candidate() -> None:
    """It may keep the rollout (ros/simulator_node.py) and publish it instead of running it again."""
    plan = Plan(k=4)
    s = plan.session
    for worker in ("a", "b"):
        s.heartbeat(worker, 0.0, idle=True)
    ran_by = {}
    while len(ran_by) < 4:
        for order in s.dispatch(0.5):
            ran_by[order.candidate_id] = order.worker
            assert s.on_result(reply(order), 0.5).intake is Intake.ACCEPTED
    assert set(ran_by.values()) == {"a", "b"}  # both ran candidates: the choice is not by load or by name
    for optimal in (k for k in ran_by if ran_by[k] == "b"):
        assert s.on_scores("p", "ranking", plan.ranking(optimal=optimal), 1.0)
        order = plan.optimum_order(1.0)
        assert (order.candidate_id, order.worker) == (optimal, "b")
        break


def test_the_optimums_job_goes_before_other_plans_jobs() -> None:
    first = Plan(k=1, plan_id="first")
    second = Plan(k=4, plan_id="second", session=first.session)
    s = first.session
    s.heartbeat("w", 0.0, idle=True)
    (order,) = [o for o in s.dispatch(0.0) if o.plan_id == "first"]  # w holds 2: first's job and second's 0
    s.on_result(reply(order), 0.5)
    s.on_scores("first", "ranking", first.ranking(optimal=0), 0.5)
    (optimum,) = s.dispatch(0.5)  # before second's jobs 1-3
    assert optimum.plan_id == "first" and optimum.optimum
    assert second.verdicts == []


def test_a_note_reaches_the_plan_and_remove_forgets_it() -> None:
    plan = Plan(k=1)
    plan.session.note("p", "recording stopped: disk full")
    plan.session.note("unknown", "nobody hears this")
    assert plan.session.notes("p") == ["a note", "recording stopped: disk full"]
    with pytest.raises(ValueError, match="already in flight"):
        Plan(k=1, session=plan.session)
    plan.session.remove("p")
    assert plan.session.notes("p") == [] and plan.session.scores("p") is None
    with pytest.raises(KeyError):
        plan.session.verdict("p", 0.0)


def test_a_pause_of_the_planner_itself_is_not_the_workers_silence() -> None:
    """Stopped for 20 s, the planner has not read the heartbeats queued meanwhile when its timer ticks again:
    the workers' silence counts from that tick, so they have no_worker_timeout_s to be heard of again."""
    plan = Plan(k=1)
    s = plan.session
    s.heartbeat("w", 0.0, idle=False)
    for k in range(11):
        s.tick(0.1 * k)
    s.tick(21.0)  # resumed: last heartbeat 21 s ago, none live
    assert plan.verdicts == []
    s.heartbeat("w", 21.05, idle=False)  # the queued heartbeats are read
    for k in range(1, 20):
        s.tick(21.0 + 0.1 * k)
    assert plan.verdicts == []
    for k in range(1, 111):  # then the worker really falls silent: the plan fails as without a pause
        s.tick(23.0 + 0.1 * k)
    assert [v.kind for v in plan.verdicts] == [PlanVerdict.NO_WORKER]


def test_defect5_a_planner_pause_neither_fails_nor_reassigns_its_running_jobs() -> None:
    """Issue 13 defect 5: frozen 14 s while its worker kept sending heartbeats, the planner hands out jobs
    (its timer's first act) before it has read the heartbeats queued meanwhile. The worker is not declared
    gone: its jobs stay with it (a re-assignment with max_attempts = 1 would fail the plan), and their results
    complete the plan."""
    plan = Plan(k=2, max_attempts=1)
    s = plan.session
    s.heartbeat("w", 0.0, idle=True)
    orders = s.dispatch(0.0)
    assert [o.worker for o in orders] == ["w", "w"]
    for k in range(1, 11):
        s.heartbeat("w", 0.1 * k, idle=False)
        s.dispatch(0.1 * k)
        s.tick(0.1 * k)
    assert s.dispatch(15.0) == []  # resumed: the last heartbeat read is 14 s old
    assert s.tick(15.0) == [] and plan.verdicts == []
    s.heartbeat("w", 15.01, idle=False)  # the queued heartbeats
    for order in orders:
        assert s.on_result(reply(order), 15.1).intake is Intake.ACCEPTED
    assert s.on_scores("p", "ranking", plan.ranking(optimal=1), 15.2)
    optimum = plan.optimum_order(15.2)
    assert (optimum.worker, optimum.attempt) == ("w", 0)
    s.on_result(reply(optimum), 15.3)
    assert plan.verdicts == [Verdict(PlanVerdict.DONE)]


def test_after_a_pause_a_worker_that_really_stopped_is_still_found_out() -> None:
    """The pause takes no time off a worker's silence after it: its jobs go to another worker as without it."""
    plan = Plan(k=1)
    s = plan.session
    s.heartbeat("w", 0.0, idle=False)
    (order,) = s.dispatch(0.0)
    s.tick(0.5)
    s.dispatch(20.0)  # a pause: w's heartbeat of 0.0 counts as one of 19.5
    for k in range(1, 25):  # the timer runs again: w silent up to 2.9 s of running time, live
        s.heartbeat("v", 20.0 + 0.1 * k, idle=True)
        assert s.dispatch(20.0 + 0.1 * k) == []
        s.tick(20.0 + 0.1 * k)
    (again,) = s.dispatch(22.6)  # 3.1 s: gone, its job re-assigned
    assert (again.job_id, again.worker, again.attempt) == (order.job_id, "v", 1)


def test_a_result_from_a_worker_not_given_the_job_is_ignored() -> None:
    """Issue 14: only a worker the job was handed to may answer it; a well-formed result of any other name
    (an impostor on the domain, a replayed bag) does not count, and the job stays with its worker."""
    plan = Plan(k=1)
    s = plan.session
    s.heartbeat("w", 0.0, idle=True)
    (order,) = s.dispatch(0.0)
    assert s.on_result(reply(order, worker="impostor"), 0.5).intake is Intake.NOT_GIVEN
    assert s.on_result(reply(order, worker="impostor", ok=False), 0.6).intake is Intake.NOT_GIVEN  # no re-run
    assert s.dispatch(0.7) == []
    assert s.on_result(reply(order), 1.0).intake is Intake.ACCEPTED


def test_a_late_result_of_the_worker_a_job_was_taken_from_still_counts() -> None:
    plan = Plan(k=1)
    s = plan.session
    s.heartbeat("slow", 0.0, idle=False)
    (first,) = s.dispatch(0.0)
    s.heartbeat("v", 3.5, idle=True)
    (again,) = s.dispatch(3.5)  # slow silent 3.5 s: its job goes to v
    assert again.worker == "v"
    assert s.on_result(reply(first), 4.0).intake is Intake.ACCEPTED  # handed to slow too: its result counts
    assert s.on_result(reply(again), 4.1).intake is Intake.DUPLICATE


# ---------------------------------------------------------------------------------------------- cancel
def test_a_cancelled_plan_hands_out_nothing_more_and_ignores_late_results() -> None:
    plan = Plan(k=10, max_outstanding=2)
    plan.session.heartbeat("w", 0.0, idle=True)
    out = plan.session.dispatch(0.0)
    assert len(out) == 2  # max_outstanding
    assert plan.session.on_result(reply(out[0]), 1.0).intake is Intake.ACCEPTED
    assert plan.session.cancel("p", "its caller cancelled it")
    # one of 10 rollouts ran; the verdict is final at once and says so
    assert plan.verdicts == [Verdict(PlanVerdict.CANCELLED, "cancelled (its caller cancelled it) after 1 of 10 "
                                                           "rollouts")]
    assert plan.session.verdict("p", 1.0).kind is PlanVerdict.CANCELLED
    assert not PlanVerdict.CANCELLED.ranked and PlanVerdict.CANCELLED.final
    # the 8 pending jobs are withdrawn: a worker with room gets none of them
    plan.session.heartbeat("w2", 1.0, idle=True)
    assert plan.session.dispatch(1.0) == []
    assert plan.session.on_result(reply(out[1]), 2.0).intake is Intake.CANCELLED  # was out: ignored
    assert plan.session.tick(2.0) == [] and len(plan.verdicts) == 1
    assert not plan.session.cancel("p", "again")  # one verdict per plan
    assert not plan.session.cancel("nope", "not in flight")


def test_cancelling_one_plan_leaves_the_others_jobs_alone() -> None:
    session: Session[Result, str] = Session(replace(CONFIG, max_outstanding=1), check)
    big, small = Plan(k=50, plan_id="big", session=session), Plan(k=4, plan_id="small", session=session)
    session.heartbeat("w", 0.0, idle=True)
    session.cancel("big", "its client left")
    handed = []
    for step in range(4):
        (order,) = session.dispatch(float(step))
        handed.append(order.plan_id)
        assert session.on_result(reply(order), float(step)).intake is Intake.ACCEPTED
    assert handed == ["small"] * 4 and session.dispatch(5.0) == []
    assert big.verdicts[0].reason == "cancelled (its client left) after 0 of 50 rollouts" and not small.verdicts


def test_a_call_withdrawn_from_the_line_never_gets_a_slot() -> None:
    slots = Slots(1)
    granted: list[str] = []

    def a() -> None:
        granted.append("a")

    def b() -> None:
        granted.append("b")

    assert slots.acquire(lambda: None) == 0
    assert slots.acquire(a) == 1 and slots.acquire(b) == 2
    assert slots.withdraw(a) and not slots.withdraw(a)
    slots.release()
    assert granted == ["b"] and (slots.running, slots.waiting) == (1, 0)
    assert not slots.withdraw(b)  # granted already: it releases its slot instead


# ---------------------------------------------------------------------------------------------- studies
def _ranked_and_done(plan: Plan, now: float) -> None:
    """Every candidate run, ranked with no feasible candidate: the plan is DONE, its study may start."""
    plan.run_candidates(now)
    plan.session.on_scores(plan.plan_id, "ranking", plan.ranking(optimal=-1), now)
    assert plan.verdicts == [Verdict(PlanVerdict.DONE)]


def test_study_jobs_are_ordinary_jobs_after_the_ranking_and_counted_in_the_progress() -> None:
    plan = Plan(k=3)
    s = plan.session
    s.expect_study("p", 4)
    s.heartbeat("w", 0.0, idle=True)
    first, second = s.dispatch(0.0)
    assert s.on_result(reply(first), 0.5).total == 3 + 4  # the study's jobs counted from the start
    for order in (second, *s.dispatch(0.5)):
        s.on_result(reply(order), 0.6)
    s.on_scores("p", "ranking", plan.ranking(optimal=-1), 0.7)
    assert plan.verdicts == [Verdict(PlanVerdict.DONE)]
    ended: list[Verdict] = []
    points = np.array([[0.0, 0.1 * i, 0.0] for i in range(3)])  # in the jobs' own base frames
    s.start_study("p", [2, 0, 2], np.array([[0, 2], [0, 0], [0, 2]]), points, 1.0, ended.append)
    orders = s.dispatch(1.0)  # max_outstanding = 2
    # job ids past the optimum's (K = 3): 4, 5, ...; the study job's number in its study to fill in its draw
    assert [(o.plan_id, o.job_id, o.candidate_id, o.study_job) for o in orders] == [("p", 4, 2, 0), ("p", 5, 0, 1)]
    np.testing.assert_array_equal(orders[1].point, points[1])
    got = s.on_result(reply(orders[0]), 1.5)
    assert (got.intake, got.done, got.total) == (Intake.STUDY, 4, 6)  # 3 candidates + 3 study jobs
    assert s.on_result(reply(orders[0]), 1.6).intake is Intake.DUPLICATE
    assert s.on_result(replace(reply(orders[1]), candidate_id=1), 1.6).intake is Intake.UNKNOWN_JOB
    assert s.on_result(reply(orders[1], worker="x"), 1.6).intake is Intake.NOT_GIVEN
    assert s.on_result(reply(orders[1], ok=False), 1.7).intake is Intake.MALFORMED
    rest = s.dispatch(1.8)
    assert sorted(o.study_job for o in rest) == [1, 2]  # the malformed one again, and the last
    for order in rest:
        s.on_result(reply(order), 2.0)
    assert ended == [Verdict(PlanVerdict.DONE)] and plan.verdicts == [Verdict(PlanVerdict.DONE)]
    assert [r.job_id for r in s.study_results("p")] == [4, 5, 6]
    assert s.dispatch(2.1) == [] and s.tick(2.2) == [] and ended == [Verdict(PlanVerdict.DONE)]


def test_a_study_without_jobs_is_done_at_once() -> None:
    plan = Plan(k=2)
    _ranked_and_done(plan, 1.0)
    ended: list[Verdict] = []
    plan.session.start_study("p", [], np.zeros((0, 2)), np.zeros((0, 3)), 1.0, ended.append)
    assert ended == [Verdict(PlanVerdict.DONE)] and plan.session.study_results("p") == []


@pytest.mark.parametrize("failure", ["no_worker", "attempts", "timeout"])
def test_a_study_fails_by_the_plans_rules_and_the_ranking_stands(failure: str) -> None:
    plan = Plan(k=2)
    s = plan.session
    _ranked_and_done(plan, 1.0)
    ended: list[Verdict] = []
    s.start_study("p", [0], np.zeros((1, 2)), np.zeros((1, 3)), 1.0, ended.append)
    if failure == "attempts":  # max_attempts = 3 malformed results
        for t in (1.0, 1.1, 1.2):
            s.heartbeat("w", t, idle=False)
            (order,) = s.dispatch(t)
            s.on_result(reply(order, ok=False), t)
        s.tick(1.3)
        assert ended[0].kind is PlanVerdict.FAILED_ATTEMPTS and "study job 3 (candidate 0)" in ended[0].reason
    elif failure == "no_worker":  # the last heartbeat at 1.0, no_worker_timeout_s = 10
        s.tick(10.5)
        assert ended == []
        s.tick(11.5)
        assert ended[0].kind is PlanVerdict.NO_WORKER
    else:  # a worker holds the job, plan_timeout_s = 100 from the plan's start
        for t in np.arange(1.0, 101.0, 0.5):
            s.heartbeat("w", t, idle=False)
            s.dispatch(t)
            s.tick(t)
        assert ended[0].kind is PlanVerdict.TIMED_OUT
    assert len(ended) == 1 and plan.verdicts == [Verdict(PlanVerdict.DONE)] and s.scores("p") == "ranking"
    assert s.dispatch(200.0) == []


def test_a_cancel_during_the_study_ends_the_study_and_the_ranking_stands() -> None:
    plan = Plan(k=2)
    s = plan.session
    _ranked_and_done(plan, 1.0)
    ended: list[Verdict] = []
    s.start_study("p", [0, 1, 0], np.zeros((3, 2)), np.zeros((3, 3)), 1.0, ended.append)
    s.heartbeat("w", 1.0, idle=True)
    first, second = s.dispatch(1.0)
    assert s.on_result(reply(first), 1.1).intake is Intake.STUDY
    assert s.cancel("p", "its client cancelled it")
    assert ended == [Verdict(PlanVerdict.CANCELLED, "study cancelled (its client cancelled it) after 1 of 3 study "
                                                    "rollouts")]
    assert plan.verdicts == [Verdict(PlanVerdict.DONE)] and s.scores("p") == "ranking"
    assert s.dispatch(1.2) == []  # the study's last job is withdrawn
    assert s.on_result(reply(second), 1.3).intake is Intake.UNKNOWN_JOB
    assert not s.cancel("p", "again")
