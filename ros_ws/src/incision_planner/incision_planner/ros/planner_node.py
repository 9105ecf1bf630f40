"""Planner: receives the scene, serves PlanIncision, farms the candidates out to the simulator workers.

One call: validate the scene topics and the request -> publish the plan's scene (latched) -> one job per
candidate, handed to live workers as they have room (re-assigning the jobs of a worker that stops sending
heartbeats, and re-running malformed results) -> wait for the scorer's complete ranking -> one more job, the
optimum run again by a worker that publishes its trajectory -> publish the result and reply; the recorder (a
process of its own) closes the plan's bag and writes its report after the answer.

The node declares its parameters, feeds what it hears to the plan session (:mod:`..planning.session`: slots,
jobs, results, the failure policy) and publishes what the session hands back. The service callback is a
coroutine awaiting a future the session completes, so it never blocks an executor thread; several calls can
be in flight at once and share the workers. The PlanIncision action (:mod:`.plan_action`) runs the same call
with feedback, and stops it when its client cancels the goal or leaves.
"""

from __future__ import annotations

import itertools
import threading
import time
import uuid
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from incision_msgs_py.msg import PlannerSession, PlanResult, PlanScores, RolloutJob, RolloutResult, WorkerStatus
from incision_msgs_py.srv import PlanIncision
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import PointCloud2

from ..bag.writer import BagLimits
from ..core.robots import robot_entry
from ..core.rollout import Outcome
from ..core.scene import BUILTIN_SCENE_DIR, Scene, apply_overrides, load_scene
from ..core.validation import SceneInputError
from ..planning.bounds import RequestBounds, check_sizes
from ..planning.goals import Cancellation
from ..planning.intake import IntakeRules, PlanCall, PlanRequest
from ..planning.session import Intake, PlanVerdict, Session, SessionConfig, Verdict
from ..planning.study_driver import StudyAnswer, StudyDriver
from . import topics
from .convert import ReceivedScene, SceneCache, scene_from_msgs
from .messages import (
    make_job,
    own_candidates,
    record_from_result_msg,
    request_from_msg,
    result_check,
    rollout_from_result_msg,
    scores_ranking,
    set_study_job,
    weights_from_msg,
)
from .params import declare_parameters
from .plan_action import PlanAction
from .plan_outputs import PlanOutputs, copy_result, plan_result, set_studies
from .runtime import ProgressLog, spin_node


@dataclass(frozen=True)
class PlannerConfig:
    """The planner's ROS parameters (see config/planner.yaml). Zero/empty means "the scene file's value".

    scene_file : scene.json whose settings (robot, tool, gains, dt, steps, seed, weights, grid) are the defaults.
    frame_id : frame every scene topic must be in ("" = any, as long as they agree).
    robot : "" or a name of the robot registry (core/robots.py).   steps, dt, path_duration_s : simulation overrides.
    tumour_radius : rho in metres (0 = the radius that encloses the tumour cloud).
    always_record : record every plan even when the request does not ask.
    bag_dir : the recording root: every bag goes inside it (a request's ``bag_dir`` names a directory in it,
        see :func:`..planning.recording.resolve_bag_dir`).   allow_client_bag_dirs : whether a request may.
    max_bag_bytes, min_free_bytes : a bag's size limit and the free space its file system keeps (0 = none);
        recording stops when one is reached, and the answer says so.
    write_report : next to each recorded plan's bag, write its report (heat maps, 3-D trace, report.md).
    worker_timeout_s : heartbeat silence after which a worker is gone and its jobs re-assigned.
    job_timeout_s : a job out longer than this is re-assigned (0 = never).
    no_worker_timeout_s : fail a plan when no worker has been seen for this long.
    scorer_timeout_s : fail a plan when the scorer has not ranked it this long after the last result.
    plan_timeout_s : fail a plan that takes longer than this in all.
    max_outstanding : jobs a worker holds at once.
    max_attempts : runs of one candidate (re-runs after malformed or failed results, lost workers) before the
        plan fails naming it (0 = never give up).
    max_plans : plans run at once; further calls wait in line (each with the scene of its call). At most the
        workers' cache_plans and the plan-scene history (16), so every worker has every running plan's scene.
    max_candidates, max_path_poses, max_cloud_points, max_study_draws : the request bounds
        (:class:`..planning.bounds.RequestBounds`).
    call_queue_depth : calls the service's DDS reader holds before the planner takes them (a burst beyond
        it would be dropped unanswered; rclpy's default is 10).
    """

    scene_file: str = ""
    frame_id: str = ""
    robot: str = ""
    steps: int = 0
    dt: float = 0.0
    path_duration_s: float = 0.0
    tumour_radius: float = 0.0
    always_record: bool = False
    write_report: bool = True
    bag_dir: str = "plans"
    allow_client_bag_dirs: bool = True
    max_bag_bytes: int = 1 << 30
    min_free_bytes: int = 1 << 30
    worker_timeout_s: float = 3.0
    job_timeout_s: float = 0.0
    no_worker_timeout_s: float = 10.0
    scorer_timeout_s: float = 10.0
    plan_timeout_s: float = 1800.0
    max_outstanding: int = 3
    max_attempts: int = 5
    max_plans: int = 8
    max_candidates: int = RequestBounds.max_candidates
    max_path_poses: int = RequestBounds.max_path_poses
    max_cloud_points: int = RequestBounds.max_cloud_points
    max_study_draws: int = RequestBounds.max_study_draws
    call_queue_depth: int = 1000

    def __post_init__(self) -> None:
        if self.robot:
            robot_entry(self.robot)  # raises naming the registry's robots
        for name in ("steps", "dt", "path_duration_s", "tumour_radius"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")
        if not 1 <= self.max_plans <= topics.PLAN_SCENE_QOS.depth:
            raise ValueError(f"max_plans: must be in [1, {topics.PLAN_SCENE_QOS.depth}], got {self.max_plans}")
        if self.call_queue_depth < 1:
            raise ValueError(f"call_queue_depth: must be >= 1, got {self.call_queue_depth}")
        self.session()  # validates the life-cycle settings
        self.bounds()
        self.bag_limits()

    def session(self) -> SessionConfig:
        """The plan life cycle's settings: the parameters of the same names."""
        return SessionConfig(**{f.name: getattr(self, f.name) for f in fields(SessionConfig)})

    def bounds(self) -> RequestBounds:
        """The request bounds: the parameters of the same names."""
        return RequestBounds(**{f.name: getattr(self, f.name) for f in fields(RequestBounds)})

    def bag_limits(self) -> BagLimits:
        return BagLimits(max_bytes=self.max_bag_bytes, min_free_bytes=self.min_free_bytes)

    def intake(self) -> IntakeRules:
        """What a request may ask: the bounds and the recording policy."""
        return IntakeRules(self.bounds(), self.bag_dir, self.allow_client_bag_dirs, self.always_record)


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
        self.base_scene = self._base_scene(load_scene(self.config.scene_file or BUILTIN_SCENE_DIR))
        self.settings = self.base_scene.settings
        self.session: Session[RolloutResult, PlanScores] = Session(self.config.session(), result_check)
        self.studies = StudyDriver(self.session, record_from_result_msg, rollout_from_result_msg)
        self.rules = self.config.intake()
        self._lock = threading.Lock()
        self._scene_msgs: dict[str, Any] = {}
        self._scene_cache = SceneCache()  # an unchanged scene: one copy of its clouds for every plan
        self._plan_counter = itertools.count(1)

        inputs, graph = MutuallyExclusiveCallbackGroup(), ReentrantCallbackGroup()
        for topic in topics.SCENE_INPUTS:
            self.create_subscription(topic.type, topic.name, self._scene_callback(topic.name), topic.qos,
                                     callback_group=inputs)
        for msg_type, topic, callback, qos in (
            (WorkerStatus, topics.WORKER_STATUS, self._on_worker_status, topics.HEARTBEAT),
            (RolloutResult, topics.RESULTS, self._on_result, topics.RESULTS_QOS),
            (PlanScores, topics.SCORES, self._on_scores, topics.PLAN_SCENE_QOS),
        ):
            self.create_subscription(msg_type, topic, callback, qos, callback_group=graph)
        self._jobs_pub = self.create_publisher(RolloutJob, topics.JOBS, topics.STREAM)
        # Re-sends results the scorer is missing: a worker killed while delivering may have reached the planner
        # but not the scorer (each reader is served on its own).
        self._results_pub = self.create_publisher(RolloutResult, topics.RESULTS, topics.RESULTS_QOS)
        # This run's session: workers serve it (their heartbeats say so), jobs and results carry it; a replayed
        # bag's jobs and results (another session) are nobody's.
        self.session_id = uuid.uuid4().hex
        planner_session = PlannerSession(session_id=self.session_id)
        planner_session.header.stamp = self.get_clock().now().to_msg()
        self._progress_log = ProgressLog()  # per-result lines: at most one per plan every 2 s
        self.outputs = PlanOutputs(self, self.settings.chain.build(), self.config.write_report,
                                   self._on_recording_error, planner_session, self.config.bag_limits())
        self.create_timer(0.1, self._tick, callback_group=MutuallyExclusiveCallbackGroup())
        # A deep request queue: a burst of calls waits in line instead of overwriting calls not yet taken.
        calls = topics.service_qos(self.config.call_queue_depth)
        self.create_service(PlanIncision, topics.SERVICE, self._on_plan, qos_profile=calls,
                            callback_group=ReentrantCallbackGroup())
        self.plan_action = PlanAction(self, self._plan)
        self.get_logger().info(
            f"planner ready: {len(self.base_scene.candidates)} default candidates, {self.settings.steps} steps of "
            f"{self.settings.dt} s, robot {self.settings.chain.robot.model}; service and action {topics.SERVICE}"
        )

    def _base_scene(self, scene: Scene) -> Scene:
        """What the scene topics leave to the planner: the scene file's settings, weights, default candidates,
        path duration and body (the arm stays out of it), with the parameters' overrides (zero / empty: the file's)."""
        c = self.config
        s = apply_overrides(scene, steps=c.steps or None, dt=c.dt or None, robot=c.robot or None,
                            duration=c.path_duration_s or None)
        return Scene(name="scene topics", frame_id="", forbidden=np.zeros((0, 3)), tumour_center=np.zeros(3),
                     tumour_radius=0.0, path_poses=np.zeros((0, 7)), duration=s.duration, candidates=s.candidates,
                     settings=s.settings, weights=s.weights, body_vertices=scene.body_vertices,
                     body_faces=scene.body_faces)

    # ------------------------------------------------------------------ inputs: fed to the session
    def _scene_callback(self, topic: str) -> Any:
        def receive(msg: Any) -> None:
            with self._lock:
                self._scene_msgs[topic] = msg
            self.get_logger().info(f"received {topic}")

        return receive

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
            getattr(log, level)(f"plan {msg.plan_id}: " + line.format(msg=msg, problem=got.problem))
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
            if order.study_job >= 0:
                study_job = self.studies.job(order.plan_id, order.study_job)
                if study_job is None:
                    continue  # its study ended while the order was made
                set_study_job(job, study_job)
            self._jobs_pub.publish(job)

    def _tick(self) -> None:
        """Hand out jobs, apply the session's verdicts, re-send the results the scorer lacks."""
        now = time.monotonic()
        self._dispatch(now)
        for resend in self.session.tick(now):
            if resend.candidate_ids:
                self.get_logger().warning(f"plan {resend.plan_id}: the scorer lacks {len(resend.candidate_ids)} "
                                          f"result(s) {resend.candidate_ids[:10]}: re-sending them")
            for result in resend.results:
                self._results_pub.publish(result)

    # ------------------------------------------------------------------ the call
    def _intake(self, request: PlanIncision.Request) -> tuple[PlanRequest, ReceivedScene]:
        """The scene topics and the request, checked; raises SceneInputError / ValueError naming the field."""
        with self._lock:
            msgs = dict(self._scene_msgs)
        missing = [t for t in (topics.SCENE_FORBIDDEN, topics.SCENE_PATH) if t not in msgs]
        if missing:
            raise ValueError(
                f"scene: no message received yet on {', '.join(missing)} (publish them latched: reliable, "
                f"transient local; {topics.SCENE_TUMOUR} and {topics.SCENE_CANDIDATES} are optional)"
            )
        region = None if own_candidates(request) else msgs.get(topics.SCENE_CANDIDATES)  # else the default
        check_sizes(self.rules.bounds, clouds={t: m.width * m.height for t, m in msgs.items()
                                               if isinstance(m, PointCloud2)},
                    paths={topics.SCENE_PATH: len(msgs[topics.SCENE_PATH].poses)},
                    candidates={} if region is None else {topics.SCENE_CANDIDATES: len(region.poses)})
        inputs = (msgs[topics.SCENE_FORBIDDEN], msgs.get(topics.SCENE_TUMOUR), msgs[topics.SCENE_PATH], region)
        with self._lock:  # calls run concurrently
            received = self._scene_cache.get(inputs, lambda: scene_from_msgs(
                self.base_scene, *inputs, expected_frame=self.config.frame_id or None,
                tumour_radius=self.config.tumour_radius))
        return request_from_msg(request, received.scene.candidates, self.rules), received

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

        plan_id = f"plan_{time.strftime('%Y%m%d_%H%M%S')}_{next(self._plan_counter)}"
        if received.notes:
            self.get_logger().warning(f"plan {plan_id}: {'; '.join(received.notes)}")
        call = asked.call(plan_id, received.scene, received.dropped_points, received.notes, called_at)
        if cancellation is not None:
            cancellation.plan_id = plan_id
        if not await self._acquire_slot(plan_id, cancellation):
            response.success, response.plan_id = False, plan_id
            response.message = f"cancelled ({cancellation.reason if cancellation else ''}) while waiting for a " \
                               f"slot: 0 rollouts ran"
            return response
        try:
            return copy_result(await self._run_plan(call, cancellation), response)
        except Exception as error:  # a bug must not take the planner down: the caller gets the error
            self.get_logger().error(f"plan {plan_id}: internal error: {error!r}")
            await self.outputs.abandon(plan_id)
            response.success, response.plan_id = False, plan_id
            response.message = f"internal error: {error!r}"
            return response
        finally:
            self.session.remove(plan_id)
            self.outputs.ended(plan_id)
            self.session.slots.release()

    async def _acquire_slot(self, plan_id: str, cancellation: Cancellation | None = None) -> bool:
        """Wait for one of the ``max_plans`` slots (FIFO). False when the call was cancelled while in line."""
        granted = Future()

        def grant() -> None:
            granted.set_result(True)

        def leave(_why: str) -> bool:
            left = self.session.slots.withdraw(grant)
            if left:
                granted.set_result(False)
            return left

        queued = self.session.slots.acquire(grant)
        if queued:
            self.get_logger().info(f"plan {plan_id}: waiting for a slot ({self.config.max_plans} plans running, "
                                   f"{queued} in line)")
            if cancellation is not None:
                cancellation.waiting(queued, leave)
            return bool(await granted)  # the plan that finished handed its slot over
        return True

    async def _run_plan(self, call: PlanCall, cancellation: Cancellation | None = None) -> PlanResult:
        plan_id, scene, log = call.plan_id, call.scene, self.get_logger()
        bag_path, notes = await self.outputs.start(call)
        finished = Future()
        self.session.start(plan_id, scene.candidates, self.settings.steps, time.monotonic(), finished.set_result,
                           tuple(notes))
        if cancellation is not None:
            cancellation.bind(lambda why: self.session.cancel(plan_id, why))
        self.session.expect_study(plan_id, call.study.rollouts(len(scene.candidates)))
        self._dispatch(time.monotonic())
        workers = self.session.live_workers(time.monotonic()) or "none yet"
        log.info(f"plan {plan_id}: {len(scene.candidates)} candidates, {len(scene.forbidden)} forbidden points, "
                 f"{len(scene.path_poses)} path poses; workers: {workers}")
        verdict: Verdict = await finished
        if verdict.kind is PlanVerdict.CANCELLED:
            log.warning(f"plan {plan_id}: {verdict.reason}")
            await self.outputs.abandon(plan_id)  # its bag closes now, marked incomplete
        elif verdict.kind is PlanVerdict.OPTIMUM_LOST:
            log.warning(f"plan {plan_id}: {verdict.reason}")
            self.session.note(plan_id, verdict.reason)
        elif not verdict.kind.ranked:
            log.error(f"plan {plan_id} failed: {verdict.reason}")
        answer = await self._run_studies(call) if verdict.kind.ranked and call.study.asked else None
        result = plan_result(call, self.session.scores(plan_id) if verdict.kind.ranked else None, verdict.reason,
                             self.session.notes(plan_id), time.monotonic() - call.called_at,
                             self.get_clock().now().to_msg(), log)
        if answer is not None:
            set_studies(result, answer, scene)
        result.bag_path = bag_path
        self.outputs.finish(result)  # answered now: the recorder closes the bag and writes the report
        return result

    async def _run_studies(self, call: PlanCall) -> StudyAnswer | None:
        """Hand out the call's study jobs as ordinary jobs, wait for every result, summarise them (core's
        functions, as offline: planning/study_driver.py). None, noted in the answer, when the study failed."""
        scores = self.session.scores(call.plan_id)
        assert scores is not None
        finished = Future()
        run = self.studies.start(call, weights_from_msg(scores.weights, "scores.weights"),
                                 scores.optimal_candidate_id, time.monotonic(), finished.set_result)
        try:
            self.get_logger().info(f"plan {call.plan_id}: {len(run.jobs)} study jobs")
            self._dispatch(time.monotonic())
            verdict: Verdict = await finished
        finally:
            self.studies.end(call.plan_id)
        if verdict.kind is not PlanVerdict.DONE:
            self.get_logger().error(f"plan {call.plan_id}: the studies failed: {verdict.reason}")
        return self.studies.answer(call, run, verdict)


def main(args: list[str] | None = None) -> None:
    # One thread: every callback is short and the plan calls are coroutines (they await the session's futures),
    # so nothing waits for a second thread. rclpy's multi-threaded executor rebuilt its wait set about twice per
    # callback (once to hand it to its pool, once when the pool was done) and cost the planner ~0.5 s more CPU
    # per 60-candidate plan (1.1-1.3 s against 0.6-0.7 s, measured), taken from the workers on 2 cores.
    spin_node(args, PlannerNode, before_destroy=lambda node: node.outputs.close())

if __name__ == "__main__":
    main()
