"""The PlanIncision action (issue 13, defect 4's cancellation): its goal and result are the service's request and
response; a cancelled goal, or one whose client left, stops its plan and frees the workers; the cancel's
bookkeeping without ROS (planning.goals).

The graph tests share ONE graph (2 reference workers, 200-step rollouts, about 0.3 s each): a 10^4-candidate
plan (a 100 x 100 grid, the largest a call may ask) would keep both workers busy for about half an hour.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from action_msgs.msg import GoalStatus
from graph_helpers import BackgroundNode, Client
from incision_msgs_py.action import PlanIncision as PlanIncisionAction
from incision_msgs_py.msg import PlanProgress, PlanResult, RolloutJob
from incision_msgs_py.srv import PlanIncision
from rclpy.action import ActionClient
from test_robustness import Feeder, assert_same_answer, log_count, request, start_graph, stop_graph

from incision_planner.apps.local_graph import LocalGraph
from incision_planner.planning.goals import Cancellation, client_left, eta_s
from incision_planner.ros import topics
from incision_planner.ros.plan_outputs import copy_fields

WORKERS = 2
MAX_OUTSTANDING = 3  # the planner's default: jobs a worker holds at once
#: s; a job the planner published before its plan ended may still be in delivery when the end is seen
IN_DELIVERY_S = 0.5


# ---------------------------------------------------------------------------------------------- the interface
def test_the_goal_is_the_request_and_the_result_the_response() -> None:
    """Field for field, names and types, in order: a field appended to the .srv must be appended to the .action
    (the planner converts by names, so nothing else changes)."""
    assert PlanIncisionAction.Goal.get_fields_and_field_types() == PlanIncision.Request.get_fields_and_field_types()
    assert PlanIncisionAction.Result.get_fields_and_field_types() == \
        PlanIncision.Response.get_fields_and_field_types()
    progress = PlanProgress.get_fields_and_field_types()
    feedback = PlanIncisionAction.Feedback.get_fields_and_field_types()
    assert dict(list(feedback.items())[:len(progress)]) == progress  # the progress topic's fields first
    assert set(feedback) - set(progress) == {"waiting"}


def test_conversion_goes_by_field_names() -> None:
    req = request((8, 14), record=True, bag_dir="x", use_grid=False)
    goal = copy_fields(req, PlanIncisionAction.Goal())
    assert copy_fields(goal, PlanIncision.Request()) == req
    result = PlanResult(plan_id="p", success=True, message="m", f=1.5)
    through_action = copy_fields(copy_fields(result, PlanIncisionAction.Result()), PlanIncision.Response())
    assert through_action == copy_fields(result, PlanIncision.Response())
    assert (through_action.plan_id, through_action.success, through_action.message, through_action.f) == \
        ("p", True, "m", 1.5)


def test_the_action_sits_beside_the_service_in_the_table() -> None:
    (row,) = [s for s in topics.SERVICES if s.action]
    assert row.name == topics.ACTION == topics.SERVICE and row.type is PlanIncisionAction
    assert row.servers == (topics.PLANNER,) and row.clients == (topics.CLIENT,)


# ---------------------------------------------------------------------------------------------- without ROS
def test_a_cancel_stops_the_stage_the_call_is_in_once() -> None:
    stopped: list[tuple[str, str]] = []
    places: list[int] = []
    cancellation = Cancellation(on_waiting=places.append)
    cancellation.waiting(2, lambda why: stopped.append(("line", why)) is None)
    cancellation.bind(lambda why: stopped.append(("plan", why)) is None)  # got its slot: the plan runs
    assert cancellation.cancel("its client cancelled it") and not cancellation.cancel("again")
    assert stopped == [("plan", "its client cancelled it")] and places == [2] and cancellation.stopped
    # cancelled before its stage was bound: the stage stops as soon as it binds
    early = Cancellation()
    assert early.cancel("its client left") and not early.stopped
    early.bind(lambda why: stopped.append(("late", why)) is None)
    assert stopped[-1] == ("late", "its client left") and early.stopped
    # a cancel that comes too late (the plan had ended) stops nothing
    late = Cancellation()
    late.bind(lambda why: False)
    assert late.cancel("its client cancelled it") and not late.stopped


def test_a_client_has_left_when_every_client_seen_at_acceptance_is_gone() -> None:
    assert client_left({"a"}, set()) and client_left({"a"}, {"b"})
    assert not client_left({"a", "b"}, {"b", "c"})  # one of them may have sent it
    assert not client_left(set(), set())  # not seen yet: unknown, kept


def test_eta_is_the_rest_at_the_rate_so_far() -> None:
    assert eta_s(0, 10, 5.0) == -1.0
    assert eta_s(2, 10, 5.0) == pytest.approx(8 * 2.5)
    assert eta_s(10, 10, 5.0) == 0.0


# ---------------------------------------------------------------------------------------------- the graph
def big_grid(**fields: Any) -> PlanIncisionAction.Goal:
    """A 100 x 100 grid at 1 cm around the paper's grid (10^4 candidates: max_candidates, accepted)."""
    goal = PlanIncisionAction.Goal(use_grid=True, **fields)
    g = goal.grid
    g.origin.x, g.origin.y, g.origin.z = -0.29, -0.0944, 0.75
    g.axis_1.y, g.axis_2.z, g.step = 1.0, 1.0, 0.01
    g.i_min, g.i_max, g.j_min, g.j_max = -50, 49, -50, 49
    return goal


def wait(condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Until ``condition`` (a background node's thread makes it true)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"{what}: not within {timeout_s} s"
        time.sleep(0.05)


class Watcher(BackgroundNode):
    """Every job on the jobs topic (with the ``time.monotonic()`` it came) and every plan's answer, as they come."""

    def __init__(self, domain: int) -> None:
        super().__init__(domain, "job_watcher")
        self.jobs: list[tuple[float, RolloutJob]] = []
        self.results: list[PlanResult] = []
        self.node.create_subscription(RolloutJob, topics.JOBS, lambda m: self.jobs.append((time.monotonic(), m)),
                                      topics.STREAM)
        self.node.create_subscription(PlanResult, topics.PLAN_RESULT, self.results.append, topics.LATCHED)
        self.start()

    def jobs_of(self, plan_id: str, after: float = -math.inf) -> set[int]:
        return {job.job_id for t, job in self.jobs if job.plan_id == plan_id and t > after}


class GoalClient(BackgroundNode):
    """An action client in a process of its own (a context of its own here): one goal, its feedback and result."""

    def __init__(self, domain: int, name: str) -> None:
        super().__init__(domain, name)
        self.action = ActionClient(self.node, PlanIncisionAction, topics.ACTION)
        self.feedback: list[PlanIncisionAction.Feedback] = []
        self.start()

    def send(self, goal: PlanIncisionAction.Goal) -> Any:
        """Send the goal; its handle once accepted."""
        assert self.action.wait_for_server(timeout_sec=60)
        future = self.action.send_goal_async(goal, feedback_callback=lambda m: self.feedback.append(m.feedback))
        wait(future.done, 60, "the goal's acceptance")
        handle = future.result()
        assert handle.accepted
        return handle

    def close(self) -> None:
        self.action.destroy()  # else it holds the node, and the process's participant, past the context's end
        super().close()

    def wait_for_results(self, count: int) -> PlanIncisionAction.Feedback:
        wait(lambda: bool(self.feedback) and self.feedback[-1].done >= count, 120, f"{count} results")
        return self.feedback[-1]


@dataclass
class ActionGraph:
    graph: LocalGraph
    client: Client  # publishes the scene, calls the service
    watcher: Watcher
    idle_answer: PlanIncision.Response  # the 4-candidate call on the idle graph
    domain: int

    def assert_serves_as_when_idle(self) -> None:
        """A normal 4-candidate call is answered, as the same call on the idle graph was."""
        assert_same_answer(self.client.call(request(), timeout_s=120), self.idle_answer)
        self.graph.check_alive()


@pytest.fixture(scope="module")
def action_graph(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ActionGraph]:
    tmp = tmp_path_factory.mktemp("plan_action")
    graph, client = start_graph(tmp, workers=WORKERS, planner=[f"bag_dir:={tmp / 'bags'}", "write_report:=false"])
    watcher = None
    try:
        domain = int(graph.env["ROS_DOMAIN_ID"])
        watcher = Watcher(domain)
        Feeder(graph, client).scene()
        client.wait_for_workers({f"/simulator_{k + 1}" for k in range(WORKERS)})
        idle = client.call(request(), timeout_s=300)
        assert idle.success, idle.message
        yield ActionGraph(graph, client, watcher, idle, domain)
    finally:
        if watcher is not None:
            watcher.close()
        stop_graph(graph, client)


ROLLOUTS = re.compile(r"^cancelled \((?P<why>[^)]*)\) after (?P<done>\d+) of 10000 rollouts")


@pytest.mark.graph
def test_defect4_a_cancelled_plan_stops_and_frees_the_workers(action_graph: ActionGraph) -> None:
    """Issue 13 defect 4: a 10^4-candidate plan abandoned by its caller kept the workers busy until plan_timeout_s
    (30 min; a service cannot tell that its caller left). As an action goal, a cancel after its first results
    ends it CANCELED at once: no job of it is handed out any more, its bag is closed incomplete, and a normal call
    right after is answered exactly as on the idle graph."""
    g = action_graph
    caller = GoalClient(g.domain, "cancelling_client")
    try:
        handle = caller.send(big_grid(record=True))
        progress = caller.wait_for_results(2)
        assert progress.total == 10_000 and progress.eta_s > 0 and progress.waiting == 0
        cancel = handle.cancel_goal_async()
        wait(cancel.done, 30, "the cancel's answer")
        assert [bytes(c.goal_id.uuid) for c in cancel.result().goals_canceling] == [bytes(handle.goal_id.uuid)]
        result = handle.get_result_async()
        wait(result.done, 30, "the cancelled goal's end")
        ended_at = time.monotonic()
    finally:
        caller.close()
    answer = result.result()
    assert answer.status == GoalStatus.STATUS_CANCELED
    assert answer.result.plan_id == progress.plan_id and not answer.result.success
    match = ROLLOUTS.match(answer.result.message)
    assert match and match["why"] == "its client cancelled it", answer.result.message
    done = int(match["done"])
    assert progress.done <= done < 10_000
    # the bag: closed at once, marked incomplete
    status = g.client.wait_for_recording(progress.plan_id, timeout_s=60)
    assert status.bag_closed and not status.bag_complete and Path(status.bag_path).is_dir()
    g.assert_serves_as_when_idle()
    # no job of the cancelled plan after its end; before it, each job handed out was one of the `done` rollouts
    # or one a worker held (at most MAX_OUTSTANDING each) when the plan stopped
    assert g.watcher.jobs_of(progress.plan_id, after=ended_at + IN_DELIVERY_S) == set()
    assert done <= len(g.watcher.jobs_of(progress.plan_id)) <= done + WORKERS * MAX_OUTSTANDING


@pytest.mark.graph
def test_a_plan_whose_action_client_left_is_cancelled(action_graph: ActionGraph) -> None:
    """The caller goes away (its node leaves the graph) without a cancel: its plan is cancelled all the same."""
    g = action_graph
    leaving = GoalClient(g.domain, "leaving_client")
    try:
        leaving.send(big_grid())
        plan_id = leaving.wait_for_results(1).plan_id
    finally:
        leaving.close()
    wait(lambda: any(r.plan_id == plan_id for r in g.watcher.results), 60, "the plan's end")
    ended_at = time.monotonic()
    answer = next(r for r in g.watcher.results if r.plan_id == plan_id)
    match = ROLLOUTS.match(answer.message)
    assert match and match["why"] == "its client left", answer.message
    assert log_count(g.graph, rf"plan {plan_id}: its action client left the graph") == 1
    g.assert_serves_as_when_idle()
    assert g.watcher.jobs_of(plan_id, after=ended_at + IN_DELIVERY_S) == set()
