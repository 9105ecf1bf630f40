"""Planner: receives the scene, serves PlanIncision (service and action), farms the candidates out to the workers.

One call: validate the scene topics and the request -> publish the plan's scene (latched) -> one job per
candidate to live workers -> the scorer's complete ranking -> the optimum's job, whose worker publishes its
trajectory -> the result and the reply; the recorder (a process of its own) closes the bag after the answer.
The node declares its parameters and topics and feeds what it hears to the plan session
(:mod:`..planning.session`); its calls (:mod:`..planning.calls`) are coroutines awaiting futures the session
completes, so several share the workers at once.
"""

from __future__ import annotations

import threading
import time
import uuid
from dataclasses import dataclass, replace
from typing import Any

from incision_msgs_py.msg import PlannerSession, PlanScores, RolloutJob, RolloutResult, WorkerStatus
from incision_msgs_py.srv import PlanIncision
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import PointCloud2

from ..bag.writer import BagLimits
from ..core.model import Outcome
from ..core.scene import load_scene
from ..core.validation import SceneInputError
from ..planning.bounds import check_sizes
from ..planning.calls import PlanCalls, Unanswered
from ..planning.config import PlannerSettings
from ..planning.goals import Cancellation
from ..planning.intake import PlanRequest
from ..planning.session import Intake, Session
from ..planning.study_driver import StudyDriver
from . import topics
from .convert import ReceivedScene, SceneCache, scene_from_msgs
from .diagnostics import planner_health, publish_diagnostics
from .messages import (
    make_job,
    own_candidates,
    ranked_with,
    record_from_result_msg,
    request_from_msg,
    result_check,
    rollout_from_result_msg,
    scores_ranking,
    set_study_job,
)
from .params import declare_parameters, loaded_from, watch_parameters
from .plan_action import PlanAction
from .plan_outputs import PlanOutputs, copy_result
from .runtime import ProgressLog, log_at, publish_if_up, spin_node
from .scene_inputs import SceneInputs


@dataclass(frozen=True)
class PlannerConfig(PlannerSettings):
    """The planner's ROS parameters (:class:`..planning.config.PlannerSettings`), and its bags' disk bounds."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.bag_limits()

    def bag_limits(self) -> BagLimits:
        return BagLimits(max_bytes=self.max_bag_bytes, min_free_bytes=self.min_free_bytes)


# How the planner logs a result the plan does not count: (level, line) by intake, the line formatted with the
# result ``msg`` and the intake's ``problem``. Accepted results are logged as progress.
_NOT_COUNTED = {
    Intake.UNKNOWN_JOB: ("warning", "result for unknown job {msg.job_id} ignored"),
    Intake.NOT_GIVEN: ("warning", "result of {msg.worker!r} for job {msg.job_id}, which it was not given: ignored"),
    Intake.MALFORMED: ("warning", "malformed result from {msg.worker} for candidate {msg.candidate_id} "
                                  "({problem}): re-run"),
    Intake.OPTIMUM: ("info", "the optimum re-run by {msg.worker} (its trajectory is on "
                             f"{topics.OPTIMAL_JOINT_STATES})"),
}
# Results after which the worker has room again: jobs are handed out at once, not at the next tick.
_ROOM_AGAIN = (Intake.MALFORMED, Intake.ACCEPTED, Intake.OPTIMUM, Intake.STUDY)


class PlannerNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("planner", **kwargs)
        self.config: PlannerConfig = declare_parameters(self, PlannerConfig)
        self.base_scene = self.config.base_scene(loaded_from(self, "scene_file", self.config.scene_directory(),
                                                             load_scene))
        self.settings, self.rules = self.base_scene.settings, self.config.intake()
        self.session: Session[RolloutResult, PlanScores] = Session(self.config.session(), result_check)
        watch_parameters(self, lambda: self.config, self._reconfigure)
        self._lock = threading.Lock()
        self._scene_cache = SceneCache()  # an unchanged scene: one copy of its clouds for every plan

        inputs, graph = MutuallyExclusiveCallbackGroup(), ReentrantCallbackGroup()
        self.scene_inputs = SceneInputs(self, inputs)  # as received: the plans' bags record them
        for msg_type, topic, callback, qos in (
            (WorkerStatus, topics.WORKER_STATUS, self._on_worker_status, topics.HEARTBEAT),
            (RolloutResult, topics.RESULTS, self._on_result, topics.RESULTS_QOS),
            (PlanScores, topics.SCORES, self._on_scores, topics.PLAN_SCENE_QOS),
        ):
            self.create_subscription(msg_type, topic, callback, qos, callback_group=graph)
        self._jobs_pub = self.create_publisher(RolloutJob, topics.JOBS, topics.STREAM)
        # Re-sends results the scorer lacks: a worker killed while delivering may have reached the planner only.
        self._results_pub = self.create_publisher(RolloutResult, topics.RESULTS, topics.RESULTS_QOS)
        self.session_id = uuid.uuid4().hex  # this run's: workers serve it, jobs and results carry it (not a bag's)
        planner_session = PlannerSession(session_id=self.session_id)
        planner_session.header.stamp = self.get_clock().now().to_msg()
        self._progress_log = ProgressLog()  # per-result lines: at most one per plan every 2 s
        self.outputs = PlanOutputs(self, self.settings.chain.build(), self.config.write_report,
                                   self._on_recording_error, planner_session, self.config.bag_limits())
        self.studies = StudyDriver(self.session, record_from_result_msg, rollout_from_result_msg)
        self.calls = PlanCalls(self.session, self.studies, self.outputs, self._dispatch, Future, self.get_logger(),
                               ranked_with, self.settings.steps)
        self.create_timer(0.1, self._tick, callback_group=MutuallyExclusiveCallbackGroup())
        # A deep request queue: a burst of calls waits in line instead of overwriting calls not yet taken.
        calls = topics.service_qos(self.config.call_queue_depth)
        self.create_service(PlanIncision, topics.SERVICE, self._on_plan, qos_profile=calls,
                            callback_group=ReentrantCallbackGroup())
        self.plan_action = PlanAction(self, self._plan)
        publish_diagnostics(self, lambda: planner_health(self))
        self.get_logger().info(
            f"planner ready: {len(self.base_scene.candidates)} default candidates, {self.settings.steps} steps of "
            f"{self.settings.dt} s, robot {self.settings.chain.robot.model}; service and action "
            f"{self.resolve_service_name(topics.SERVICE)}")

    def _reconfigure(self, config: PlannerConfig) -> None:
        """Parameters set at run time (the others are read only): the request bounds and the verdicts' timeouts."""
        self.config, self.rules, self.session.config = config, config.intake(), config.session()

    # ------------------------------------------------------------------ inputs: fed to the session
    def _on_worker_status(self, msg: WorkerStatus) -> None:
        if msg.session_id == self.session_id:  # a worker that has heard of this session (else: not ours yet)
            self.session.heartbeat(msg.worker, time.monotonic(), idle=not msg.busy and msg.queued == 0)

    def _on_result(self, msg: RolloutResult) -> None:
        if msg.session_id != self.session_id:  # another session's (a replayed bag, an earlier planner)
            return
        got = self.session.on_result(msg, time.monotonic())
        log = self.get_logger()
        if got.intake in _NOT_COUNTED:
            level, line = _NOT_COUNTED[got.intake]
            log_at(log, level, f"plan {msg.plan_id}: " + line.format(msg=msg, problem=got.problem))
        elif got.intake in (Intake.STUDY, Intake.ACCEPTED):
            progress = self.outputs.progress(msg.plan_id, got, len(self.session.live_workers(time.monotonic())))
            self.plan_action.feedback(progress)
            # done/total count jobs: the candidates' rollouts and the study jobs the call asked for
            what = f"study job {msg.job_id}, candidate" if got.intake is Intake.STUDY else "candidate"
            self._progress_log.log(log, f"plan {msg.plan_id}: {got.done}/{got.total} jobs done ({what} "
                                   f"{msg.candidate_id}: {Outcome(msg.reason).label} from {msg.worker})",
                                   msg.plan_id, final=got.done >= got.total)
        if got.intake in _ROOM_AGAIN:
            self._dispatch(time.monotonic())  # the worker has room again: don't leave it idle until the tick

    def _on_scores(self, msg: PlanScores) -> None:
        if self.session.on_scores(msg.plan_id, msg, scores_ranking(msg), time.monotonic()):
            self._dispatch(time.monotonic())  # the optimum's job

    def _on_recording_error(self, plan_id: str, message: str) -> None:
        self.get_logger().error(f"plan {plan_id}: {message}")
        self.session.note(plan_id, message)

    # ------------------------------------------------------------------ outputs: what the session decides
    def _dispatch(self, now: float) -> None:
        """Hand pending jobs to workers with room (on every result, at a plan's start, and on the timer)."""
        for order in self.session.dispatch(now):
            if order.attempt:
                self.get_logger().warning(f"plan {order.plan_id}: candidate {order.candidate_id} re-assigned to "
                                          f"{order.worker} (attempt {order.attempt + 1})")
            job = make_job(order.plan_id, order.job_id, order.worker, order.attempt, order.candidate_id,
                           order.index, order.point)
            job.publish_optimum, job.session_id = order.optimum, self.session_id
            if order.study_job >= 0 and not set_study_job(job, self.studies.job(order.plan_id, order.study_job)):
                continue  # its study ended while the order was made
            publish_if_up(self, self._jobs_pub, job)

    def _tick(self) -> None:
        """Hand out jobs, apply the session's verdicts, re-send the results the scorer lacks."""
        now = time.monotonic()
        self._dispatch(now)
        for resend in self.session.tick(now):
            if resend.candidate_ids:
                self.get_logger().warning(f"plan {resend.plan_id}: the scorer lacks {len(resend.candidate_ids)} "
                                          f"result(s) {resend.candidate_ids[:10]}: re-sending them")
            for result in resend.results:
                publish_if_up(self, self._results_pub, result)

    # ------------------------------------------------------------------ the call
    def _intake(self, request: PlanIncision.Request) -> tuple[PlanRequest, ReceivedScene]:
        """The scene topics and the request, checked; raises SceneInputError / ValueError naming the field."""
        held = self.scene_inputs.snapshot()
        msgs = {topic: h.msg for topic, h in held.items()}
        forbidden, tumour, path, candidates, names = (self.resolve_topic_name(t.name) for t in topics.SCENE_INPUTS)
        missing = [t for t in (forbidden, path) if t not in msgs]
        if missing:
            raise ValueError(f"scene: no message received yet on {', '.join(missing)} (publish them latched: "
                             f"reliable, transient local; {tumour}, {candidates} and {names} are optional)")
        region = None if own_candidates(request) else msgs.get(candidates)  # else the default
        check_sizes(self.rules.bounds, clouds={t: m.width * m.height for t, m in msgs.items()
                                               if isinstance(m, PointCloud2)},
                    paths={path: len(msgs[path].poses)},
                    candidates={} if region is None else {candidates: len(region.poses)})
        inputs = (msgs[forbidden], msgs.get(tumour), msgs[path], region, msgs.get(names))
        with self._lock:  # calls run concurrently
            received = self._scene_cache.get(inputs, lambda: scene_from_msgs(
                self.base_scene, *inputs, expected_frame=self.config.frame_id or None,
                tumour_radius=self.config.tumour_radius))
        asked = request_from_msg(request, received.scene.candidates, self.rules)
        return replace(asked, scene_inputs=tuple(held.values())), received

    async def _on_plan(self, request: PlanIncision.Request, response: PlanIncision.Response) -> Any:
        return await self._plan(request, response)

    async def _plan(self, request: PlanIncision.Request, response: PlanIncision.Response,
                    cancellation: Cancellation | None = None) -> Any:
        """THE plan call, of the service and of the action (whose goals may be cancelled: ``cancellation``)."""
        called_at = time.monotonic()
        try:
            asked, received = self._intake(request)
        except Exception as error:  # a check that fails in any way refuses the call, never kills the planner
            response.success = False
            response.message = str(error) if isinstance(error, (SceneInputError, ValueError)) else (
                f"request not checked: internal error {error!r}")
            self.get_logger().error(f"PlanIncision rejected: {response.message}")
            return response
        answer = await self.calls.run(asked, received.scene, received.dropped_points, received.notes, called_at,
                                      cancellation)
        if isinstance(answer, Unanswered):
            response.success, response.plan_id, response.message = False, answer.plan_id, answer.message
            return response
        return copy_result(answer, response)


def main(args: list[str] | None = None) -> None:
    # One thread: every callback is short and the plan calls are coroutines (they await the session's futures).
    spin_node(args, PlannerNode, before_destroy=lambda node: node.outputs.close())

if __name__ == "__main__":
    main()
