"""Planner: receives the scene, serves PlanIncision, farms the candidates out to the simulator workers.

One call: validate the scene topics and the request -> publish the plan's scene (latched) -> queue one job per
candidate and hand them to live workers as they have room (re-assigning the jobs of a worker that stops
sending heartbeats, and re-running malformed results) -> wait for the scorer's complete ranking -> reply,
publish the result, close the plan's bag.

The service callback is a coroutine awaiting a future that other callbacks complete, so it never blocks an
executor thread; several calls can be in flight at once and share the workers.
"""

from __future__ import annotations

import itertools
import json
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseArray
from incision_msgs_py.msg import (
    PlanProgress,
    PlanResult,
    PlanScene,
    PlanScores,
    RolloutJob,
    RolloutResult,
    WorkerStatus,
)
from incision_msgs_py.srv import PlanIncision
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from ..bag.errors import BagError
from ..core.chain import RobotSpec
from ..core.metrics import CostWeights
from ..core.rollout import Outcome, RolloutScene, SimulationSettings
from ..core.scene import BUILTIN_SCENE_DIR, Candidates, Scene, enclosing_sphere, load_scene, settings_to_json
from ..core.search import rollout_engine
from ..core.urdf import chain_urdf
from ..planning.dispatch import Dispatcher
from . import topics
from .conversions import SceneInputError, msgs_to_points, pose_array_to_array, scene_from_msgs
from .messages import grid_from_msg, make_job, make_plan_scene, point_msg, result_problem, weights_from_msg
from .params import declare_parameters
from .recorder import PlanRecorder
from .runtime import spin_node
from .visualization import scene_markers, trace_markers


@dataclass(frozen=True)
class PlannerConfig:
    """The planner's ROS parameters (see config/planner.yaml). Zero/empty means "the scene file's value".

    scene_file : scene.json whose settings (robot, tool, gains, dt, steps, seed, weights, grid) are the defaults.
    frame_id : frame every scene topic must be in ("" = any, as long as they agree).
    robot : "" | "kuka_lwr4plus" | "panda".   steps, dt, path_duration_s : simulation overrides.
    tumour_radius : rho in metres (0 = the radius that encloses the tumour cloud).
    always_record : record every plan even when the request does not ask.   bag_dir : where bags go.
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
    worker_timeout_s: float = 3.0
    job_timeout_s: float = 0.0
    no_worker_timeout_s: float = 10.0
    scorer_timeout_s: float = 10.0
    plan_timeout_s: float = 1800.0
    max_outstanding: int = 3
    max_attempts: int = 5
    max_plans: int = 8

    def __post_init__(self) -> None:
        if self.robot not in ("", "kuka_lwr4plus", "panda"):
            raise ValueError(f"robot: expected '', 'kuka_lwr4plus' or 'panda', got {self.robot!r}")
        for name in ("steps", "dt", "path_duration_s", "tumour_radius", "job_timeout_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")
        for name in ("worker_timeout_s", "no_worker_timeout_s", "scorer_timeout_s", "plan_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be positive, got {getattr(self, name)}")
        if self.max_outstanding < 1:
            raise ValueError(f"max_outstanding: must be >= 1, got {self.max_outstanding}")
        if self.max_attempts < 0:
            raise ValueError(f"max_attempts: must be >= 0, got {self.max_attempts}")
        if not 1 <= self.max_plans <= topics.PLAN_SCENE_QOS.depth:
            raise ValueError(f"max_plans: must be in [1, {topics.PLAN_SCENE_QOS.depth}], got {self.max_plans}")


@dataclass
class _Plan:
    """One plan in flight."""

    plan_id: str
    frame_id: str
    candidates: Candidates
    steps: int
    started: float
    future: Future
    recording: bool
    notes: list[str] = field(default_factory=list)
    scores: PlanScores | None = None
    last_result_at: float = 0.0
    dropped_points: int = 0
    settings: dict[str, Any] = field(default_factory=dict)
    results: dict[int, RolloutResult] = field(default_factory=dict)  # the accepted result of each candidate
    resent_at: float = 0.0


class PlannerNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("planner", **kwargs)
        self.config: PlannerConfig = declare_parameters(self, PlannerConfig)
        scene = load_scene(self.config.scene_file or BUILTIN_SCENE_DIR)
        self.settings, self.weights, self.default_candidates, self.duration = self._defaults(scene)
        self.dispatcher = Dispatcher(self.config.max_outstanding, self.config.worker_timeout_s,
                                     self.config.job_timeout_s, max_attempts=self.config.max_attempts)
        self._plans: dict[str, _Plan] = {}
        self._lock = threading.Lock()
        self._scene_msgs: dict[str, Any] = {}
        self._plan_counter = itertools.count(1)
        self._running = 0  # plans holding one of the max_plans slots
        self._slot_waiters: deque[Future] = deque()  # calls waiting for a slot, first come first served
        self._report_lock = threading.Lock()
        self._last_worker_seen = -math.inf

        inputs = MutuallyExclusiveCallbackGroup()
        self._graph_group = ReentrantCallbackGroup()
        service_group = ReentrantCallbackGroup()
        for topic, msg_type in ((topics.SCENE_FORBIDDEN, PointCloud2), (topics.SCENE_TUMOUR, PointCloud2),
                                (topics.SCENE_PATH, PoseArray), (topics.SCENE_CANDIDATES, PoseArray)):
            self.create_subscription(msg_type, topic, self._scene_callback(topic), topics.LATCHED,
                                     callback_group=inputs)
        self.create_subscription(WorkerStatus, topics.WORKER_STATUS, self._on_worker_status, topics.HEARTBEAT,
                                 callback_group=self._graph_group)
        self.create_subscription(RolloutResult, topics.RESULTS, self._on_result, topics.RESULTS_QOS,
                                 callback_group=self._graph_group)
        self.create_subscription(PlanScores, topics.SCORES, self._on_scores, topics.PLAN_SCENE_QOS,
                                 callback_group=self._graph_group)
        self._plan_scene_pub = self.create_publisher(PlanScene, topics.PLAN_SCENE, topics.PLAN_SCENE_QOS)
        self._jobs_pub = self.create_publisher(RolloutJob, topics.JOBS, topics.STREAM)
        # Re-sends results the scorer is missing: a worker killed while delivering may have reached the planner
        # but not the scorer (each reader is served on its own).
        self._results_pub = self.create_publisher(RolloutResult, topics.RESULTS, topics.RESULTS_QOS)
        self._progress_pub = self.create_publisher(PlanProgress, topics.PROGRESS, topics.STREAM)
        self._result_pub = self.create_publisher(PlanResult, topics.PLAN_RESULT, topics.LATCHED)
        self._scene_markers_pub = self.create_publisher(MarkerArray, topics.SCENE_MARKERS, topics.LATCHED)
        self._trace_markers_pub = self.create_publisher(MarkerArray, topics.TRACE_MARKERS, topics.LATCHED)
        self._optimal_joints_pub = self.create_publisher(JointState, topics.OPTIMAL_JOINT_STATES,
                                                         topics.JOINT_STATES_QOS)
        self._chain = self.settings.chain.build()
        self._description_pub = self.create_publisher(String, topics.ROBOT_DESCRIPTION, topics.LATCHED)
        self._description_pub.publish(String(data=chain_urdf(self._chain)))
        self.recorder = PlanRecorder(f"{self.get_name()}_recorder", self.context, self._on_recording_error)
        self.create_timer(0.1, self._tick, callback_group=MutuallyExclusiveCallbackGroup())
        self.create_service(PlanIncision, topics.SERVICE, self._on_plan, callback_group=service_group)
        self.get_logger().info(
            f"planner ready: {len(self.default_candidates)} default candidates, {self.settings.steps} steps of "
            f"{self.settings.dt} s, robot {self.settings.chain.robot.model}; service {topics.SERVICE}"
        )

    def _defaults(self, scene: Any) -> tuple[SimulationSettings, CostWeights, Candidates, float]:
        settings = scene.settings
        c = self.config
        if c.steps:
            settings = replace(settings, steps=c.steps)
        if c.dt:
            settings = replace(settings, dt=c.dt)
        if c.robot == "panda":
            settings = replace(settings, chain=replace(settings.chain, robot=RobotSpec.panda()))
        elif c.robot == "kuka_lwr4plus":
            settings = replace(settings, chain=replace(settings.chain, robot=RobotSpec()))
        return settings, scene.weights, scene.candidates, c.path_duration_s or scene.duration

    # ------------------------------------------------------------------ inputs
    def _scene_callback(self, topic: str) -> Any:
        def receive(msg: Any) -> None:
            with self._lock:
                self._scene_msgs[topic] = msg
            self.get_logger().info(f"received {topic}")

        return receive

    def _on_worker_status(self, msg: WorkerStatus) -> None:
        now = time.monotonic()
        self.dispatcher.heartbeat(msg.worker, now, idle=not msg.busy and msg.queued == 0)
        self._last_worker_seen = now

    def _on_result(self, msg: RolloutResult) -> None:
        with self._lock:
            plan = self._plans.get(msg.plan_id)
        if plan is None:
            return
        job = self.dispatcher.job(msg.plan_id, msg.job_id)
        if job is None or job.candidate_id != msg.candidate_id:
            self.get_logger().warning(f"plan {msg.plan_id}: result for unknown job {msg.job_id} ignored")
            return
        problem = result_problem(msg, plan.steps, job.point)
        if problem:
            if msg.reason == Outcome.NOT_EVALUATED and msg.reason_text:  # the worker says why it failed
                problem = f"{problem}: {msg.reason_text}"
            self.get_logger().warning(f"plan {msg.plan_id}: malformed result from {msg.worker} for candidate "
                                      f"{msg.candidate_id} ({problem}): re-run")
            self.dispatcher.reject(msg.plan_id, msg.job_id, msg.worker, f"{msg.worker}: {problem}")
            self._dispatch(time.monotonic())
            return
        if not self.dispatcher.complete(msg.plan_id, msg.job_id):
            return
        self._dispatch(time.monotonic())  # the worker has room again: don't leave it idle until the next tick
        plan.last_result_at = time.monotonic()
        plan.results[msg.candidate_id] = msg
        done, total = self.dispatcher.progress(msg.plan_id)
        progress = PlanProgress(plan_id=msg.plan_id, done=done, total=total,
                                workers=len(self.dispatcher.live_workers(time.monotonic())),
                                elapsed_s=time.monotonic() - plan.started)
        progress.header.stamp = self.get_clock().now().to_msg()
        self._progress_pub.publish(progress)
        self.get_logger().info(
            f"plan {msg.plan_id}: {done}/{total} candidates ({Outcome(msg.reason).label} from {msg.worker})"
        )
        self._maybe_finish(plan)

    def _on_scores(self, msg: PlanScores) -> None:
        with self._lock:
            plan = self._plans.get(msg.plan_id)
        if plan is None:
            return
        plan.scores = msg
        self._maybe_finish(plan)

    def _on_recording_error(self, plan_id: str, message: str) -> None:
        self.get_logger().error(f"plan {plan_id}: {message}")
        with self._lock:
            plan = self._plans.get(plan_id)
        if plan is not None:
            plan.notes.append(message)

    # ------------------------------------------------------------------ the plan
    def _maybe_finish(self, plan: _Plan) -> None:
        scores = plan.scores
        if scores is None or not scores.complete or not self.dispatcher.is_complete(plan.plan_id):
            return
        if not plan.future.done():
            plan.future.set_result(("ok", scores))

    def _fail(self, plan: _Plan, message: str) -> None:
        if not plan.future.done():
            plan.future.set_result(("error", message))

    def _dispatch(self, now: float) -> None:
        """Hand pending jobs to workers with room (on every result, at a plan's start, and on the timer)."""
        for job in self.dispatcher.assign(now):
            if job.attempt:
                self.get_logger().warning(
                    f"plan {job.plan_id}: candidate {job.candidate_id} re-assigned to {job.worker} "
                    f"(attempt {job.attempt + 1})"
                )
            self._jobs_pub.publish(make_job(job.plan_id, job.job_id, job.worker or "", job.attempt,
                                            job.candidate_id, job.index, job.point))

    def _tick(self) -> None:
        """Hand out jobs, and fail plans that cannot finish (no worker, no scorer, overall timeout)."""
        now = time.monotonic()
        self._dispatch(now)
        with self._lock:
            plans = list(self._plans.values())
        live = self.dispatcher.live_workers(now)
        for plan in plans:
            if plan.future.done():
                continue
            exhausted = self.dispatcher.exhausted(plan.plan_id)
            if exhausted:
                job = exhausted[0]
                self._fail(plan, f"candidate {job.candidate_id} {list(job.index)} failed {job.attempt} times "
                                 f"(max_attempts); last: {job.problem}")
            elif not live and now - max(plan.started, self._last_worker_seen) > self.config.no_worker_timeout_s:
                self._fail(plan, f"no simulator worker available for {self.config.no_worker_timeout_s:g} s "
                                 f"(start one with `simulator`)")
            elif now - plan.started > self.config.plan_timeout_s:
                self._fail(plan, f"plan timed out after {self.config.plan_timeout_s:g} s")
            elif self.dispatcher.is_complete(plan.plan_id) and now - plan.last_result_at > self.RESEND_AFTER_S \
                    and now - plan.resent_at > self.RESEND_AFTER_S and now - plan.last_result_at <= \
                    self.config.scorer_timeout_s:
                self._resend_missing(plan, now)
            elif (self.dispatcher.is_complete(plan.plan_id)
                  and now - plan.last_result_at > self.config.scorer_timeout_s):
                self._fail(plan, f"the scorer did not rank the plan within {self.config.scorer_timeout_s:g} s "
                                 f"of the last result (is `scorer` running?)")

    def _prepare(self, request: PlanIncision.Request) -> tuple[Any, Candidates, CostWeights, bool, list[str]]:
        """Validate the scene and the request; raises SceneInputError / ValueError naming the field."""
        with self._lock:
            msgs = dict(self._scene_msgs)
        missing = [t for t in (topics.SCENE_FORBIDDEN, topics.SCENE_PATH) if t not in msgs]
        if missing:
            raise ValueError(
                f"scene: no message received yet on {', '.join(missing)} (publish them latched: reliable, "
                f"transient local; {topics.SCENE_TUMOUR} and {topics.SCENE_CANDIDATES} are optional)"
            )
        arrays = scene_from_msgs(
            msgs[topics.SCENE_FORBIDDEN], msgs.get(topics.SCENE_TUMOUR), msgs[topics.SCENE_PATH],
            duration_s=self.duration, dt=self.settings.dt, expected_frame=self.config.frame_id or None,
            k1=self.settings.gains.k1,
        )
        notes = list(arrays.notes)
        if len(request.candidates):
            candidates = Candidates.from_points(msgs_to_points(request.candidates, "request.candidates"))
        elif request.use_grid:
            candidates = grid_from_msg(request.grid).candidates()
        elif topics.SCENE_CANDIDATES in msgs:
            region = pose_array_to_array(msgs[topics.SCENE_CANDIDATES], "candidates", min_poses=1)
            if region.frame_id and region.frame_id != arrays.frame_id:
                raise SceneInputError("candidates.header.frame_id",
                                      f"{region.frame_id!r} differs from the scene frame {arrays.frame_id!r}")
            candidates = Candidates.from_points(region.poses[:, :3])
        else:
            candidates = self.default_candidates
        weights = weights_from_msg(request.weights, "request.weights") if request.override_weights else self.weights
        return arrays, candidates, weights, request.override_weights, notes

    async def _on_plan(self, request: PlanIncision.Request, response: PlanIncision.Response) -> Any:
        started = time.monotonic()
        try:
            arrays, candidates, weights, override, notes = self._prepare(request)
        except (SceneInputError, ValueError) as error:
            response.success = False
            response.message = str(error)
            self.get_logger().error(f"PlanIncision rejected: {error}")
            return response

        plan_id = f"plan_{time.strftime('%Y%m%d_%H%M%S')}_{next(self._plan_counter)}"
        if notes:
            self.get_logger().warning(f"plan {plan_id}: {'; '.join(notes)}")
        if arrays.f_delta_enabled:
            centre, radius = enclosing_sphere(arrays.tumour.points)
            radius = self.config.tumour_radius or radius
            if not (np.all(np.isfinite(centre)) and math.isfinite(radius)):
                message = (f"tumour: its enclosing sphere is not finite (centre {np.asarray(centre).tolist()}, "
                           f"radius {radius}): coordinates out of range")
                response.success, response.message = False, message
                self.get_logger().error(f"PlanIncision rejected: {message}")
                return response
        else:
            centre, radius = np.zeros(3), 0.0
        await self._acquire_slot(plan_id)
        try:
            return await self._run_plan(request, response, plan_id, started, arrays, candidates, weights, override,
                                        notes, centre, radius)
        except Exception as error:  # a bug must not take the planner down: the caller gets the error
            self.get_logger().error(f"plan {plan_id}: internal error: {error!r}")
            await self._in_thread(lambda: self.recorder.stop(plan_id, quiet_s=0.0))  # close its bag, if open
            response.success, response.plan_id = False, plan_id
            response.message = f"internal error: {error!r}"
            return response
        finally:
            self.dispatcher.remove_plan(plan_id)
            with self._lock:
                self._plans.pop(plan_id, None)
            self._release_slot()

    RESEND_AFTER_S = 2.0  # every candidate answered this long ago but the scorer's ranking is incomplete

    def _resend_missing(self, plan: _Plan, now: float) -> None:
        """Publish again the accepted results the scorer's latest ranking does not hold."""
        scored = {s.candidate_id for s in plan.scores.candidates} if plan.scores is not None else set()
        missing = sorted(set(plan.results) - scored)
        plan.resent_at = now
        if missing:
            self.get_logger().warning(f"plan {plan.plan_id}: the scorer lacks {len(missing)} result(s) "
                                      f"{missing[:10]}: re-sending them")
            for candidate_id in missing:
                self._results_pub.publish(plan.results[candidate_id])

    async def _acquire_slot(self, plan_id: str) -> None:
        """Wait for one of the ``max_plans`` slots (FIFO)."""
        with self._lock:
            if self._running < self.config.max_plans and not self._slot_waiters:
                self._running += 1
                return
            waiter = Future()
            self._slot_waiters.append(waiter)
            queued = len(self._slot_waiters)
        self.get_logger().info(f"plan {plan_id}: waiting for a slot ({self.config.max_plans} plans running, "
                               f"{queued} in line)")
        await waiter  # the plan that finished handed its slot over

    def _release_slot(self) -> None:
        with self._lock:
            waiter = self._slot_waiters.popleft() if self._slot_waiters else None
            if waiter is None:
                self._running -= 1
        if waiter is not None:
            waiter.set_result(True)

    def _in_thread(self, function: Callable[[], Any]) -> Future:
        """Run blocking work (closing a bag, writing a report) off the executor: a future to await."""
        future = Future()

        def run() -> None:
            try:
                future.set_result(function())
            except Exception as error:  # delivered to the awaiting plan
                future.set_exception(error)

        threading.Thread(target=run, name="plan-finish", daemon=True).start()
        return future

    async def _run_plan(self, request: PlanIncision.Request, response: PlanIncision.Response, plan_id: str,
                        started: float, arrays: Any, candidates: Candidates, weights: CostWeights, override: bool,
                        notes: list[str], centre: np.ndarray, radius: float) -> Any:
        plan = _Plan(plan_id=plan_id, frame_id=arrays.frame_id, candidates=candidates, steps=self.settings.steps,
                     started=time.monotonic(), future=Future(), recording=False, notes=notes,
                     dropped_points=arrays.forbidden.dropped_nonfinite
                     + (arrays.tumour.dropped_nonfinite if arrays.tumour is not None else 0))
        bag_path = ""
        if request.record or self.config.always_record:
            path = Path(request.bag_dir or self.config.bag_dir).expanduser() / plan_id
            try:
                self.recorder.start(plan_id, path)
                plan.recording = True
                bag_path = str(path)
            except (BagError, OSError) as error:
                plan.notes.append(f"not recorded: {error}")
                self.get_logger().error(f"plan {plan_id}: not recorded: {error}")
        with self._lock:
            self._plans[plan_id] = plan

        plan_scene = make_plan_scene(
            plan_id, arrays.frame_id, arrays.forbidden.points, centre, radius, arrays.path.poses, self.duration,
            self.settings, weights, override, len(candidates), self.get_clock().now().to_msg(),
        )
        plan_scene.candidates = [point_msg(p) for p in candidates.points]
        self._plan_scene_pub.publish(plan_scene)
        self._scene_markers_pub.publish(
            scene_markers(arrays.frame_id, arrays.forbidden.points, centre, radius, arrays.path.poses))
        self.dispatcher.add_plan(plan_id, candidates.points, candidates.indices, plan.started)
        self._dispatch(time.monotonic())
        self.get_logger().info(
            f"plan {plan_id}: {len(candidates)} candidates, {len(arrays.forbidden)} forbidden points, "
            f"{len(arrays.path)} path poses; workers: {self.dispatcher.live_workers(time.monotonic()) or 'none yet'}"
        )
        status, payload = await plan.future
        elapsed = time.monotonic() - started
        self.dispatcher.remove_plan(plan_id)
        result = PlanResult(plan_id=plan_id, planning_time_s=elapsed, dropped_points=plan.dropped_points)
        result.settings_json = json.dumps({
            **settings_to_json(self.settings, weights), "frame_id": arrays.frame_id, "duration_s": self.duration,
            "tumour_center": [float(x) for x in centre], "tumour_radius": radius,
            "forbidden_points": len(arrays.forbidden), "path_poses": len(arrays.path), "candidates": len(candidates),
        })
        result.header.stamp = self.get_clock().now().to_msg()
        result.header.frame_id = arrays.frame_id
        optimum = None
        if status == "ok":
            self._fill_result(result, payload, candidates, arrays.frame_id)
            if result.success:
                geometry = RolloutScene(forbidden=arrays.forbidden.points, tumour_center=centre,
                                        tumour_radius=radius, path_poses=arrays.path.poses, duration=self.duration)
                optimum = self._publish_optimum(geometry, candidates.points[result.optimal_candidate_id],
                                                arrays.frame_id, plan_id)
        else:
            result.success = False
            result.message = payload
            self.get_logger().error(f"plan {plan_id} failed: {payload}")
        if plan.notes:
            result.message = "; ".join([result.message, *plan.notes]) if result.message else "; ".join(plan.notes)
        if plan.recording:
            result.bag_path = bag_path
            self._result_pub.publish(result)

            def finish() -> None:  # waits for the recorder to catch up: not on an executor thread
                self.recorder.stop(plan_id)
                if self.config.write_report and result.candidates:
                    with self._report_lock:
                        self._write_report(result, arrays, centre, radius, candidates, optimum,
                                           Path(bag_path + "_report"))

            await self._in_thread(finish)
        else:
            self._result_pub.publish(result)
        with self._lock:
            self._plans.pop(plan_id, None)
        for name in ("success", "message", "plan_id", "optimal", "optimal_index", "optimal_candidate_id", "f",
                     "f_f", "f_delta", "f_kappa", "candidates", "dropped_points", "bag_path", "planning_time_s",
                     "settings_json"):
            setattr(response, name, getattr(result, name))
        return response

    def _write_report(self, result: PlanResult, arrays: Any, centre: np.ndarray, radius: float,
                      candidates: Candidates, optimum: Any, out_dir: Path) -> None:
        """The plan report next to its bag; a failure is logged and noted, the plan's answer stands."""
        try:
            from ..report import write_report
            from ..report.trace import trace_from_joint_positions
            from .messages import plan_json_from_scores

            plan_json = plan_json_from_scores(result.candidates, result.optimal_candidate_id if result.success
                                              else None, json.loads(result.settings_json), result.planning_time_s)
            scene = Scene(name="plan " + result.plan_id, frame_id=arrays.frame_id, forbidden=arrays.forbidden.points,
                          tumour_center=centre, tumour_radius=radius, path_poses=arrays.path.poses,
                          duration=self.duration, candidates=candidates, settings=self.settings,
                          tumour_cloud=arrays.tumour.points if arrays.tumour is not None else np.zeros((0, 3)))
            trace = None
            if optimum is not None and len(optimum.joint_positions):
                trace = trace_from_joint_positions(self._chain, optimum.point, optimum.times,
                                                   optimum.joint_positions)
            files = write_report(plan_json, scene, out_dir, trace=trace, resimulate=False)
            self.get_logger().info(f"plan {result.plan_id}: report in {files.report_md.parent}")
        except (OSError, ValueError) as error:
            self.get_logger().error(f"plan {result.plan_id}: report not written: {error}")
            result.message = "; ".join(filter(None, [result.message, f"report not written: {error}"]))

    def _publish_optimum(self, geometry: RolloutScene, point: np.ndarray, frame_id: str, plan_id: str) -> Any:
        """The optimum's rollout as a JointState stream (RViz RobotModel / Foxglove URDF replay with
        /robot_description) and its tool trace as markers. Simulated again here (deterministic, one rollout)
        rather than kept from the workers' streams."""
        rollout = rollout_engine("fast")(geometry, point, self.settings)
        for t, q in zip(rollout.times, rollout.joint_positions, strict=True):
            msg = JointState(name=self._chain.joint_names, position=[float(x) for x in q])
            msg.header.frame_id = f"{plan_id}/optimum"
            msg.header.stamp.sec = int(t)
            msg.header.stamp.nanosec = round((t - int(t)) * 1e9)
            self._optimal_joints_pub.publish(msg)
        if len(rollout.joint_positions):
            self._trace_markers_pub.publish(trace_markers(frame_id, self._chain, rollout.joint_positions, point))
        return rollout

    def _fill_result(self, result: PlanResult, scores: PlanScores, candidates: Candidates, frame_id: str) -> None:
        result.candidates = list(scores.candidates)
        best = scores.optimal_candidate_id
        if best < 0:
            result.success = False
            counts: dict[str, int] = {}
            for s in scores.candidates:
                counts[Outcome(s.reason).label] = counts.get(Outcome(s.reason).label, 0) + 1
            result.message = f"no feasible candidate (excluded: {counts})"
            result.optimal_candidate_id = 0
            result.f = result.f_f = result.f_delta = result.f_kappa = math.nan
            return
        score = next(s for s in scores.candidates if s.candidate_id == best)
        result.success = True
        result.optimal.header.frame_id = frame_id
        result.optimal.header.stamp = result.header.stamp
        result.optimal.point = score.point
        result.optimal_index = list(score.index)
        result.optimal_candidate_id = best
        result.f, result.f_f, result.f_delta, result.f_kappa = score.f, score.f_f, score.f_delta, score.f_kappa
        self.get_logger().info(
            f"plan {result.plan_id}: optimal candidate {best} {[int(v) for v in score.index]} at "
            f"[{score.point.x:.4f}, {score.point.y:.4f}, {score.point.z:.4f}] F = {score.f:.6g} "
            f"in {result.planning_time_s:.2f} s"
        )


def main(args: list[str] | None = None) -> None:
    spin_node(args, PlannerNode, threads=4, before_destroy=lambda node: node.recorder.close_all())

if __name__ == "__main__":
    main()

