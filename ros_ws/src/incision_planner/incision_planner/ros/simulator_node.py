"""Simulator worker: runs the core rollout for each job addressed to it (run several of them).

For each job: the rollout (fast engine by default), its decimated joint trajectory (to viewers as
``sensor_msgs/JointState``, to a recorded plan's recorder as one ``RolloutTrajectory``) and the candidate's metric
sets as ``RolloutResult``. A ``publish_optimum`` job publishes the trajectory as the
plan's optimum, with the tool's trace as markers, from the rollout it kept (the last ``_KEPT_ROLLOUTS`` feasible
ones) or run again. Heartbeats name the planner session it serves; only that session's plans in flight are run, so
a replayed plan bag makes no worker simulate. Rollouts run on a plain thread, so the executor keeps serving.
"""

from __future__ import annotations

import array
import math
import queue
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np
from incision_msgs_py.msg import PlannerSession, PlanScene, RolloutJob, RolloutResult, RolloutTrajectory, WorkerStatus
from rclpy.node import Node
from rclpy.publisher import Publisher
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from ..bag.cdr import joint_state_cdrs, stamps_of
from ..core import model
from ..core.chain import ToolChain
from ..core.engines import ENGINES, rollout_engine
from ..core.model import Scene, SimulationSettings
from ..core.scene import share_clouds
from ..core.studies.bases import scene_in_base
from ..core.studies.convergence import halved_step
from ..core.studies.uncertainty import apply_perturbation
from ..planning.diagnostics import worker_status
from ..planning.parameters import param
from . import topics
from .diagnostics import publish_diagnostics
from .messages import (
    failed_result_msg,
    job_base,
    job_dt_divisor,
    job_perturbation,
    plan_scene_to_core,
    point_array,
    rollout_result_to_msg,
)
from .params import declare_parameters, watch_parameters
from .runtime import ProgressLog, publish_if_up, spin_node
from .visualization import trace_markers

#: Jobs held until their plan is announced in flight (a job may overtake the announcement: another topic), at
#: most this many for at most _HOLD_S s (a replayed bag's jobs of ended plans are never announced).
_MAX_HELD_JOBS = 10000
_HOLD_S = 10.0
#: Feasible nominal rollouts kept (~250 KB each: the sets and the decimated trajectory) for the optimum's
#: re-run: the planner hands it to the worker that ran the candidate, which publishes what it kept instead of
#: simulating the same deterministic rollout again. An evicted one (a plan of many candidates) is re-run.
_KEPT_ROLLOUTS = 128


@dataclass(frozen=True)
class SimulatorConfig:
    """engine : "fast" or "reference".  heartbeat_period_s : s.
    publish_joint_states : publish each candidate's trajectory while a reader subscribes or its plan is
        recorded (the optimum's is always published).
    scene_wait_s : how long a job waits for its plan scene to arrive.
    cache_plans : plan scenes kept, least recently used dropped first (>= the planner's max_plans)."""

    engine: str = param("fast", "rollout engine: \"fast\" (compiled) or \"reference\"; a set applies from the next "
                                "job", runtime=True)
    heartbeat_period_s: float = param(0.5, "how often the worker tells the planner it is alive", "s", low=0.001)
    publish_joint_states: bool = param(True, "publish each candidate's trajectory while a reader subscribes or its "
                                             "plan is recorded (the optimum's always)", runtime=True)
    scene_wait_s: float = param(10.0, "how long a job waits for its plan scene", "s", low=0.0, runtime=True)
    cache_plans: int = param(16, "plan scenes kept, least recently used dropped first (>= the planner's max_plans)",
                             low=1, runtime=True)

    def __post_init__(self) -> None:
        if self.engine not in ENGINES:
            raise ValueError(f"engine: must be one of {tuple(ENGINES)}, got {self.engine!r}")
        if self.heartbeat_period_s <= 0:
            raise ValueError(f"heartbeat_period_s: must be positive, got {self.heartbeat_period_s}")
        if self.cache_plans < 1:
            raise ValueError(f"cache_plans: must be >= 1, got {self.cache_plans}")


@dataclass(frozen=True)
class _PlanEntry:
    """A plan scene as a worker keeps it: the rollout's geometry and settings, the robot + tool built once,
    the scene's frame (the trace markers' frame), and whether the plan is recorded."""

    scene: Scene
    settings: SimulationSettings
    chain: ToolChain
    frame_id: str
    recorded: bool = False


class SimulatorNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("simulator", **kwargs)
        self.config: SimulatorConfig = declare_parameters(self, SimulatorConfig)
        watch_parameters(self, lambda: self.config, self._reconfigure)
        self.worker = self.get_fully_qualified_name()
        self._rollout = rollout_engine(self.config.engine)
        self._scenes: OrderedDict[tuple[str, str], _PlanEntry] = OrderedDict()  # by (session id, plan id)
        # The forbidden clouds (M, 3) and their region indices (M,) or (0,) of the plan scenes that carried one, by
        # (session id, plan id): later plan scenes of an unchanged scene name their carrier, at most the topic's
        # depth back (planning/cloud_sharing.py).
        self._clouds: OrderedDict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._session_id = ""  # the live planner's session ("" until it is heard of)
        self._in_flight: set[str] = set()  # its plans in flight
        self._held: list[tuple[float, RolloutJob]] = []  # (when it came, job) before its plan's announcement
        self._scene_ready = threading.Condition()
        self._stopping = False  # set by stop() under _scene_ready: a job waiting for its scene gives up at once
        self._jobs: queue.Queue[RolloutJob | None] = queue.Queue()
        self._busy = False
        self._progress_log = ProgressLog()  # per-job lines: at most one every 2 s
        # by (session id, plan id, candidate id); only the rollouts thread uses it
        self._kept: OrderedDict[tuple[str, str, int], model.RolloutResult] = OrderedDict()

        self._results = self.create_publisher(RolloutResult, topics.RESULTS, topics.RESULTS_QOS)
        self._joints = self.create_publisher(JointState, topics.ROLLOUT_JOINT_STATES, topics.JOINT_STATES_QOS)
        self._optimal_joints = self.create_publisher(JointState, topics.OPTIMAL_JOINT_STATES,
                                                     topics.JOINT_STATES_QOS)
        self._trace_markers = self.create_publisher(MarkerArray, topics.TRACE_MARKERS, topics.LATCHED)
        self._trajectories = self.create_publisher(RolloutTrajectory, topics.ROLLOUT_TRAJECTORIES,
                                                   topics.TRAJECTORIES_QOS)
        self._status = self.create_publisher(WorkerStatus, topics.WORKER_STATUS, topics.HEARTBEAT)
        self.create_subscription(PlanScene, topics.PLAN_SCENE, self._on_plan_scene, topics.PLAN_SCENE_QOS)
        self.create_subscription(RolloutJob, topics.JOBS, self._on_job, topics.STREAM)
        self.create_subscription(PlannerSession, topics.PLANNER_SESSION, self._on_planner_session, topics.LATCHED)
        self.create_timer(self.config.heartbeat_period_s, self._heartbeat)
        self._jobs_done, self._last_job_at, self._compile = 0, -math.inf, "ready"
        publish_diagnostics(self, lambda: [worker_status(
            self.worker, self.config.engine, self._compile, self._jobs_done, time.monotonic() - self._last_job_at,
            self._busy, self._jobs.qsize())])
        self._thread = threading.Thread(target=self._work, name="rollouts", daemon=True)
        self._thread.start()
        self.get_logger().info(f"worker {self.worker} ready (engine: {self.config.engine})")
        self._heartbeat()

    # ------------------------------------------------------------------ callbacks
    def _reconfigure(self, config: SimulatorConfig) -> None:
        """Parameters set at run time: the engine runs from the next job on (the job running keeps its own)."""
        if config.engine != self.config.engine:
            self._rollout = rollout_engine(config.engine)
            self.get_logger().info(f"engine now {config.engine} (from the next job)")
        self.config = config

    def _on_plan_scene(self, msg: PlanScene) -> None:
        with self._scene_ready:
            carried = self._clouds.get((msg.session_id, msg.forbidden_from)) if msg.forbidden_from else None
        try:
            scene, settings = plan_scene_to_core(msg, *(carried or (None, None)))
        except ValueError as error:
            self.get_logger().error(f"plan {msg.plan_id}: unusable plan scene: {error}")
            return
        with self._scene_ready:  # the latest plan of the session: its clouds, if unchanged, are shared
            latest = next((e.scene for key, e in reversed(self._scenes.items()) if key[0] == msg.session_id), None)
        entry = _PlanEntry(share_clouds(scene, latest), settings, settings.chain.build(), msg.header.frame_id,
                           bool(getattr(msg, "recorded", False)))  # absent from older bags' plan scenes
        with self._scene_ready:
            if not msg.forbidden_from:
                self._clouds[(msg.session_id, msg.plan_id)] = (entry.scene.forbidden, entry.scene.forbidden_regions)
                while len(self._clouds) > topics.PLAN_SCENE_QOS.depth:
                    self._clouds.popitem(last=False)
            self._scenes[(msg.session_id, msg.plan_id)] = entry
            while len(self._scenes) > self.config.cache_plans:
                self._scenes.popitem(last=False)
            self._scene_ready.notify_all()

    def _on_planner_session(self, msg: PlannerSession) -> None:
        with self._scene_ready:
            if msg.session_id != self._session_id:
                self.get_logger().info(f"serving planner session {msg.session_id}")
            self._session_id, self._in_flight = msg.session_id, set(msg.plans)
            ready = [job for _, job in self._held if self._runnable(job)]
            self._held = [(t, job) for t, job in self._held if not self._runnable(job)]
        for job in ready:
            self._jobs.put(job)
        self._heartbeat()  # the planner hands jobs only to workers that serve its session

    def _on_job(self, job: RolloutJob) -> None:
        if job.worker != self.worker or not job.session_id:
            return
        with self._scene_ready:
            if not self._runnable(job):
                now = time.monotonic()
                self._held = [(t, held) for t, held in self._held if now - t <= _HOLD_S]
                if len(self._held) < _MAX_HELD_JOBS:
                    self._held.append((now, job))
                return
        self._jobs.put(job)

    def _runnable(self, job: RolloutJob) -> bool:
        """A job of a plan in flight of the session this worker serves (under ``_scene_ready``)."""
        return job.session_id == self._session_id and job.plan_id in self._in_flight

    def _heartbeat(self) -> None:
        # `busy` and `queued` let the planner notice a job that never reached this worker (it reports idle).
        status = WorkerStatus(worker=self.worker, queued=self._jobs.qsize(), busy=self._busy,
                              session_id=self._session_id)
        status.header.stamp = self.get_clock().now().to_msg()
        self._status.publish(status)

    # ------------------------------------------------------------------ work
    def _scene_for(self, job: RolloutJob) -> _PlanEntry | None:
        key = (job.session_id, job.plan_id)
        deadline = time.monotonic() + self.config.scene_wait_s
        with self._scene_ready:
            while key not in self._scenes:
                left = deadline - time.monotonic()
                if left <= 0 or self._stopping:
                    return None
                self._scene_ready.wait(left)
            self._scenes.move_to_end(key)  # least recently used goes first
            return self._scenes[key]

    def _work(self) -> None:
        if self.config.engine == "fast":
            # Compile (or load from numba's cache) before the first job; heartbeats go on meanwhile and say
            # busy, so the planner queues jobs here instead of thinking they were lost.
            self._busy, self._compile = True, "compiling"
            try:
                from ..core.fast import warm_up

                self.get_logger().info(f"fast engine ready in {warm_up():.1f} s")
                self._compile = "ready"
            except ImportError as error:
                self.get_logger().warning(f"fast engine unavailable ({error}): using the reference engine")
                self._compile = "unavailable"
            self._busy = False
        while True:
            job = self._jobs.get()
            if job is None:
                return
            with self._scene_ready:
                ended = not self._runnable(job)
            if ended:  # its plan ended (answered, or cancelled) while the job waited here: nobody wants it
                continue
            self._busy = True
            entry = self._scene_for(job)
            if entry is None:
                why = ("the worker stopped before the plan scene came" if self._stopping else
                       f"no plan scene for plan {job.plan_id} within scene_wait_s = {self.config.scene_wait_s:g} s")
                self.get_logger().warning(f"plan {job.plan_id}: {why}, job {job.job_id} given back")
                # re-run where the scene is (or by another worker)
                publish_if_up(self, self._results, failed_result_msg(job, self.worker, why))
                self._busy = False
                continue
            point = point_array(job.point)
            try:
                perturbation = job_perturbation(job)  # a study's draw: the anatomy moved, the plan kept
                scene = entry.scene if perturbation is None else apply_perturbation(entry.scene, perturbation)
                base = job_base(job)  # a base study's job: the scene seen from that base (the point is in it)
                scene = scene if base is None else scene_in_base(scene, base)
                halved = job_dt_divisor(job) == 2  # the convergence check: the plan scene at dt/2
                settings = halved_step(entry.settings) if halved else entry.settings
                key = (job.session_id, job.plan_id, job.candidate_id)
                nominal = perturbation is None and base is None and not halved
                kept = self._kept.pop(key, None) if job.publish_optimum and nominal else None
                result = kept if kept is not None else self._rollout(scene, point, settings)
                if nominal and not job.publish_optimum and result.feasible:  # only a feasible one can be the optimum
                    self._kept[key] = result
                    while len(self._kept) > _KEPT_ROLLOUTS:
                        self._kept.popitem(last=False)
            except Exception as error:  # a bug must not kill the worker: report it (the planner re-runs the
                # job elsewhere, then gives up after max_attempts) and carry on
                self.get_logger().error(f"plan {job.plan_id} job {job.job_id}: rollout failed: {error!r}")
                self._results.publish(failed_result_msg(job, self.worker, f"rollout failed: {error!r}"))
                self._busy = False
                continue
            try:
                self._publish_outputs(job, entry, point, result)
            except Exception as error:  # as for a rollout: a bug in the outputs must not stop the worker, and
                # the result still goes out (the joint states are for viewing and the bag)
                self.get_logger().error(f"plan {job.plan_id} job {job.job_id}: publishing the trajectory failed: "
                                        f"{error!r}")
            msg = rollout_result_to_msg(job, self.worker, result)
            msg.header.stamp = self.get_clock().now().to_msg()
            self._results.publish(msg)
            self._busy, self._jobs_done, self._last_job_at = False, self._jobs_done + 1, time.monotonic()
            how = "its rollout kept from its first run" if kept is not None else f"in {result.elapsed_s:.2f} s"
            self._progress_log.log(self.get_logger(), f"plan {job.plan_id} candidate {job.candidate_id} "
                                   f"{[int(v) for v in job.index]}: {result.outcome.label} {how}")

    def _publish_outputs(self, job: RolloutJob, entry: _PlanEntry, point: np.ndarray,
                         result: model.RolloutResult) -> None:
        """The rollout's joint trajectory: the optimum's with its trace markers, a candidate's to its viewers, and
        either, for a recorded plan, to the recorder as one message (it expands it into the bag)."""
        names = entry.chain.joint_names
        frame = f"{job.plan_id}/optimum" if job.publish_optimum else f"{job.plan_id}/candidate_{job.candidate_id}"
        if job.publish_optimum:  # for RViz / Foxglove (with /robot_description)
            self._publish_trajectory(self._optimal_joints, frame, names, result.times, result.joint_positions)
            if len(result.joint_positions):
                self._trace_markers.publish(trace_markers(entry.frame_id, entry.chain, result.joint_positions,
                                                          point))
        elif (not self.config.publish_joint_states or job.perturbed or job.at_base
              or job_dt_divisor(job) != 1):
            # A draw moves the anatomy, never the robot, so its joint states are the nominal candidate's again;
            # a study's bag holds every job's result, not B x K trajectories.
            return
        elif self._joints.get_subscription_count() > 0:  # only to a viewer: ~30k states a plan cost CPU
            self._publish_trajectory(self._joints, frame, names, result.times, result.joint_positions)
        if entry.recorded:
            # One message per rollout (latched history: this writer may match the recorder's reader only after
            # its first rollouts); the recorder writes the bag's JointState rows and /tf from it.
            self._trajectories.publish(trajectory_msg(job, frame, names, result.times, result.joint_positions,
                                                      entry.settings.steps * entry.settings.dt,
                                                      self.get_clock().now().to_msg()))

    @staticmethod
    def _publish_trajectory(publisher: Publisher, frame: str, names: list[str], times: np.ndarray,
                            joints: np.ndarray) -> None:
        """A rollout's (decimated) joint trajectory: times (K,) s from the path's start as the stamps, joints
        (K, n + m) rad; the frame names the plan and the candidate (``<plan_id>/candidate_<k>``) or the
        optimum (``<plan_id>/optimum``). Published serialized (the CDR built with numpy), ten times cheaper
        than rclpy's conversion of message objects (doc/design.md, Measurements)."""
        for data in joint_state_cdrs(frame, names, stamps_of(times), joints):
            publisher.publish(data)

    def stop(self) -> None:
        """Drop the queued jobs, give back a job waiting for its plan scene, and wait for the rollout under way (its
        result still goes out) to end."""
        with self._scene_ready:
            self._stopping = True
            self._scene_ready.notify_all()
        while True:
            try:
                self._jobs.get_nowait()
            except queue.Empty:
                break
        self._jobs.put(None)
        self._thread.join(timeout=60.0)


def trajectory_msg(job: RolloutJob, frame: str, names: list[str], times: np.ndarray, joints: np.ndarray,
                   duration_s: float, stamp: Any) -> RolloutTrajectory:
    """A rollout's trajectory as one RolloutTrajectory: times (K,) s, joints (K, len(names)) rad, flattened row by
    row (the arrays go in as ``array.array``: no per-element conversion); duration_s: steps x dt, s."""
    msg = RolloutTrajectory(plan_id=job.plan_id, candidate_id=job.candidate_id, optimum=job.publish_optimum,
                            duration_s=float(duration_s), joint_names=list(names))
    msg.header.stamp, msg.header.frame_id = stamp, frame
    msg.times_s = array.array("d", np.ascontiguousarray(times, dtype=float).tobytes())
    msg.positions = array.array("d", np.ascontiguousarray(joints, dtype=float).reshape(-1).tobytes())
    return msg


def main(args: list[str] | None = None) -> None:
    spin_node(args, SimulatorNode, threads=2, before_destroy=lambda node: node.stop())

if __name__ == "__main__":
    main()
