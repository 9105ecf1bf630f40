"""The PlanIncision action: the planner's plan call with progress feedback and cancel, beside the service.

A goal is the service's request and its result the service's response, field for field (copied by field name,
:func:`.plan_outputs.copy_fields`); feedback is the plan's progress with an estimate of the time left, or the
goal's place in line. A goal ends CANCELED when its client asks, and ABORTED (also cancelled) when every client
seen at its acceptance has left the graph (:func:`..planning.goals.client_left`; rcl_action allows CANCELED only
after a cancel request): its plan stops and its result's message says "cancelled" and how many rollouts ran.
"""

from __future__ import annotations

import threading
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

from incision_msgs_py.action import PlanIncision as PlanIncisionAction
from incision_msgs_py.msg import PlanProgress
from incision_msgs_py.srv import PlanIncision
from rclpy.action import ActionServer, CancelResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node

from ..planning.goals import Cancellation, client_left
from . import topics
from .plan_outputs import copy_fields

#: The plan call the action runs: (request, response to fill, its cancellation) -> the response.
PlanCallable = Callable[[PlanIncision.Request, PlanIncision.Response, Cancellation], Awaitable[PlanIncision.Response]]

#: The topic every action client of the plan action subscribes to (rcl_action's naming).
FEEDBACK_TOPIC = f"{topics.ACTION}/_action/feedback"


@dataclass
class _Goal:
    handle: ServerGoalHandle
    cancellation: Cancellation
    clients: frozenset[str]  # the action's clients when it was accepted (one of them sent it)


class PlanAction:
    """The planner's action server (:data:`topics.ACTION`).

    Parameters
    ----------
    node : the planner node.   plan : its plan call (the service's).
    """

    #: s; how often the goals are looked at for a cancel request or a client that left
    WATCH_S = 0.2

    def __init__(self, node: Node, plan: PlanCallable) -> None:
        self._node, self._plan = node, plan
        self._goals: dict[bytes, _Goal] = {}
        self._lock = threading.Lock()
        self._server = ActionServer(node, PlanIncisionAction, topics.ACTION, execute_callback=self._execute,
                                    cancel_callback=lambda _goal: CancelResponse.ACCEPT,
                                    callback_group=ReentrantCallbackGroup())
        node.create_timer(self.WATCH_S, self._watch, callback_group=MutuallyExclusiveCallbackGroup())

    async def _execute(self, handle: ServerGoalHandle) -> PlanIncisionAction.Result:
        key = bytes(handle.goal_id.uuid)
        goal = _Goal(handle, Cancellation(on_waiting=lambda place: self._waiting(handle, place)), self._clients())
        with self._lock:
            self._goals[key] = goal
        try:
            response = await self._plan(copy_fields(handle.request, PlanIncision.Request()), PlanIncision.Response(),
                                        goal.cancellation)
        finally:
            with self._lock:
                self._goals.pop(key, None)
        if goal.cancellation.stopped and handle.is_cancel_requested:
            handle.canceled()
        elif response.success:
            handle.succeed()
        else:
            handle.abort()
        return copy_fields(response, PlanIncisionAction.Result())

    def feedback(self, progress: PlanProgress) -> None:
        """A plan's progress: the feedback of the goal running it, if an action goal does."""
        with self._lock:
            handle = next((g.handle for g in self._goals.values() if g.cancellation.plan_id == progress.plan_id),
                          None)
        if handle is not None:
            feedback = copy_fields(progress, PlanIncisionAction.Feedback(), names=progress.get_fields_and_field_types())
            handle.publish_feedback(feedback)

    def _waiting(self, handle: ServerGoalHandle, place: int) -> None:
        feedback = PlanIncisionAction.Feedback(waiting=place, eta_s=-1.0)
        feedback.header.stamp = self._node.get_clock().now().to_msg()
        handle.publish_feedback(feedback)

    def _clients(self) -> frozenset[str]:
        """The action's clients on the graph now: the endpoint ids of its feedback subscriptions."""
        return frozenset(str(tuple(info.endpoint_gid))
                         for info in self._node.get_subscriptions_info_by_topic(FEEDBACK_TOPIC))

    def _watch(self) -> None:
        """Cancel the plans of goals whose client asked to, or left."""
        with self._lock:
            goals = list(self._goals.values())
        seen: frozenset[str] | None = None
        for goal in goals:
            if goal.handle.is_cancel_requested:
                goal.cancellation.cancel("its client cancelled it")
                continue
            seen = self._clients() if seen is None else seen
            if not goal.clients:  # accepted before discovery had seen its client
                goal.clients = seen
            elif client_left(goal.clients, seen):
                self._node.get_logger().warning(f"plan {goal.cancellation.plan_id or '(waiting)'}: its action "
                                                f"client left the graph: cancelling it")
                goal.cancellation.cancel("its client left")


__all__ = ["FEEDBACK_TOPIC", "PlanAction", "PlanCallable"]
