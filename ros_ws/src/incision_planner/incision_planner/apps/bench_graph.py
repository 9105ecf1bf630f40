"""The built-in scene's plan timed through the ROS graph (for scripts/bench.py): planner + N workers + scorer.

Starts the graph in a private domain, publishes the built-in scene, makes one untimed call (the workers load
their compiled kernels and the DDS endpoints match), then times ``repeats`` calls: the planning time the planner
reports (from the request's arrival to its answer), the call as the client sees it, the stages of the plan as
its messages mark them, and for a recorded plan the time until its bag and its report are closed, with the bag
checked after its closed status: every rollout's JointState rows as its worker sent them.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from incision_msgs_py.msg import PlanProgress, PlanScores, RecordingStatus, RolloutJob, RolloutTrajectory
from incision_msgs_py.srv import PlanIncision
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from ..bag.cdr import serialize_exact, stamps_of
from ..bag.reader import read_bag
from ..core.scene import builtin_scene
from ..ros import topics
from ..ros.convert import array_to_cloud, array_to_pose_array
from ..ros.messages import point_msg
from ..ros.scene_status import SceneStatusWatch, input_key
from .local_graph import LocalGraph


def _publish_scene_and_wait(node: Node, executor: SingleThreadedExecutor, forbidden: np.ndarray, dtype: type,
                            logs: Path) -> Any:
    """Publish the built-in scene (with ``forbidden`` (M, 3) as its cloud, x/y/z as ``dtype``) latched, and wait
    until the planner's scene status shows it holds every message published (the scene hand-over the clients
    use: :class:`..ros.scene_status.SceneStatusWatch`) and its service is up; returns the PlanIncision client. The
    publishers live as long as ``node``."""
    scene = builtin_scene()
    watch = SceneStatusWatch(node)
    publishers, published = [], {}
    for topic, msg in ((topics.SCENE_FORBIDDEN, array_to_cloud(forbidden, scene.frame_id, dtype=dtype)),
                       (topics.SCENE_TUMOUR, array_to_cloud(scene.tumour_cloud, scene.frame_id, dtype=dtype)),
                       (topics.SCENE_PATH, array_to_pose_array(scene.path_poses, scene.frame_id))):
        publisher = node.create_publisher(type(msg), topic, topics.LATCHED)
        publisher.publish(msg)
        publishers.append(publisher)
        published[node.resolve_topic_name(topic)] = input_key(msg, serialize_exact(msg))
    client = node.create_client(PlanIncision, topics.SERVICE)
    deadline = time.monotonic() + 120
    while not client.service_is_ready() or watch.lacks(published):
        executor.spin_once(timeout_sec=0.1)
        if time.monotonic() > deadline:
            raise TimeoutError(f"graph not ready ({'; '.join(watch.lacks(published)) or 'no service'}); logs in "
                               f"{logs}")
    return client


class _Watch:
    """Arrival times (``time.monotonic()``, s) at the bench client of what marks a plan's stages: its first job,
    its last accepted result, the scorer's complete ranking, and its recording's closed statuses."""

    def __init__(self, node: Node) -> None:
        self.first_job: dict[str, float] = {}
        self.all_results: dict[str, float] = {}
        self.ranked: dict[str, float] = {}
        self.bag_closed: dict[str, float] = {}
        self.bag_complete: dict[str, bool] = {}
        self.report_closed: dict[str, float] = {}
        # what the workers sent the recorder, by plan and frame: the oracle of the bag's JointStates
        self.trajectories: dict[str, dict[str, RolloutTrajectory]] = {}
        node.create_subscription(RolloutJob, topics.JOBS, self._on_job, topics.STREAM)
        node.create_subscription(RolloutTrajectory, topics.ROLLOUT_TRAJECTORIES, self._on_trajectory,
                                 topics.TRAJECTORIES_QOS)
        node.create_subscription(PlanProgress, topics.PROGRESS, self._on_progress, topics.STREAM)
        node.create_subscription(PlanScores, topics.SCORES, self._on_scores, topics.PLAN_SCENE_QOS)
        node.create_subscription(RecordingStatus, topics.RECORDING, self._on_recording, topics.PLAN_SCENE_QOS)

    def _on_job(self, msg: RolloutJob) -> None:
        self.first_job.setdefault(msg.plan_id, time.monotonic())

    def _on_trajectory(self, msg: RolloutTrajectory) -> None:
        self.trajectories.setdefault(msg.plan_id, {})[msg.header.frame_id] = msg

    def _on_progress(self, msg: PlanProgress) -> None:
        if msg.done >= msg.total:
            self.all_results.setdefault(msg.plan_id, time.monotonic())

    def _on_scores(self, msg: PlanScores) -> None:
        if msg.complete:
            self.ranked.setdefault(msg.plan_id, time.monotonic())

    def _on_recording(self, msg: RecordingStatus) -> None:
        if msg.bag_closed:
            self.bag_closed.setdefault(msg.plan_id, time.monotonic())
            self.bag_complete.setdefault(msg.plan_id, msg.bag_complete)
        if msg.report_closed:
            self.report_closed.setdefault(msg.plan_id, time.monotonic())

    def stages(self, plan_id: str, called: float, answered: float) -> dict[str, float]:
        """Where a plan's time went, s: call -> first job (dispatch), -> last result (rollouts, streams and
        results through DDS), -> complete ranking (scorer), -> answer (the optimum's re-run)."""
        job, results, ranked = self.first_job[plan_id], self.all_results[plan_id], self.ranked[plan_id]
        return {"dispatch_s": job - called, "rollouts_s": results - job, "scoring_s": ranked - results,
                "optimum_and_answer_s": answered - ranked}


def bag_trajectories_differ(bag: Path, sent: Mapping[str, RolloutTrajectory]) -> str:
    """"" when the plan bag holds each trajectory a worker sent (``sent``, by frame ``<plan_id>/candidate_<k>``
    or ``<plan_id>/optimum``) as one JointState per row: names and positions bit-equal, stamps at the row's
    simulated time after a common offset; and no other frame. Else what differs."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    rows: dict[str, list[JointState]] = {}
    for message in read_bag(bag, [topics.bag_topic(topics.ROLLOUT_JOINT_STATES),
                                  topics.bag_topic(topics.OPTIMAL_JOINT_STATES)]):
        state = deserialize_message(message.data, JointState)
        rows.setdefault(state.header.frame_id, []).append(state)
    if set(rows) - set(sent):
        return f"JointStates of frames no worker sent: {sorted(set(rows) - set(sent))[:5]}"
    for frame, trajectory in sent.items():
        got = rows.get(frame, [])
        stamps = stamps_of(trajectory.times_s)
        if len(got) != len(stamps):
            return f"{frame}: {len(got)} JointStates in the bag, the worker sent {len(stamps)} rows"
        if not got:
            continue
        positions = np.asarray(trajectory.positions, dtype=float).reshape(len(stamps), -1)
        at = np.array([s.header.stamp.sec * 1_000_000_000 + s.header.stamp.nanosec for s in got])
        if any(list(s.name) != list(trajectory.joint_names) for s in got):
            return f"{frame}: the bag's joint names differ from the worker's"
        if not np.array_equal(np.array([s.position for s in got]), positions):
            return f"{frame}: the bag's joint positions differ from the worker's"
        if not np.array_equal(at - at[0], stamps - stamps[0]):
            return f"{frame}: the bag's stamps are not the worker's simulated times after one offset"
    return ""


def plan_times(workers: int, repeats: int = 3, domain: int | None = None,
               record: bool = False, fields: Mapping[str, Any] | None = None,
               between: Callable[[], None] | None = None, namespace: str = "") -> dict[str, list[float]]:
    """``{"planning_s": [...], "call_s": [...], <stage>: [...]}`` of ``repeats`` plans of the 60-candidate
    built-in scene (stages: :meth:`_Watch.stages`); recorded (``record``), also ``bag_closed_s`` and
    ``report_closed_s``: from the call to the recorder's statuses, and ``bag_checked_complete`` (1.0: the closed
    status said complete and :func:`bag_trajectories_differ` found nothing against what the workers sent, else
    0.0). ``fields``: more PlanIncision request
    fields by name (e.g. a study's: its jobs then count in ``rollouts_s``, which ends with the last study
    result, and ``scoring_s`` is negative: the ranking came before the study). ``between``: called after each
    timed plan, once it is ranked (and recorded), while the graph is up and idle: what it times runs side by
    side with the plans (this VM's speed drifts by tens of percent over minutes). ``namespace``: the graph's and
    the client's ROS namespace ("" = root)."""
    domain = domain or (os.getpid() + 17 * workers + 7 * record) % 100 + 1
    env = {"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    scene = builtin_scene()
    logs = Path(tempfile.mkdtemp(prefix=f"bench_graph_{workers}_"))
    # The planner's recording root is the run's own directory; the request names a folder inside it (bag_dir
    # policy: a request may not write outside the root).
    graph = LocalGraph(workers=workers, log_dir=logs, planner_params=[f"bag_dir:={logs}"],
                       simulator_params=["engine:=fast"], env=env, namespace=namespace)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = Node("bench_client", namespace=namespace, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    watch = _Watch(node)
    times: dict[str, list[float]] = {}
    graph.start()

    def spin_until(done: Any, what: str) -> None:
        while not done():
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() - started > 900:
                raise TimeoutError(f"{what} not in 900 s; logs in {logs}")

    try:
        client = _publish_scene_and_wait(node, executor, scene.forbidden, np.float64, logs)
        for attempt in range(repeats + 1):
            started = time.monotonic()
            request = PlanIncision.Request(record=record, bag_dir="bags")
            for name, value in (fields or {}).items():
                setattr(request, name, value)
            future = client.call_async(request)
            spin_until(future.done, "an answer")
            answered = time.monotonic()
            response = future.result()
            while not attempt and not response.success and "no message received yet" in response.message:
                # The warm-up call may reach a planner that has matched the scene's publishers but not yet taken
                # their latched messages: call again (untimed, like the warm-up itself).
                executor.spin_once(timeout_sec=0.5)
                future = client.call_async(PlanIncision.Request(record=record, bag_dir="bags"))
                spin_until(future.done, "an answer")
                response = future.result()
            if not response.success:
                raise RuntimeError(f"plan failed: {response.message}")
            measured = {"call_s": answered - started, "planning_s": response.planning_time_s}
            spin_until(lambda: response.plan_id in watch.ranked, "the scorer's ranking")  # noqa: B023
            measured.update(watch.stages(response.plan_id, started, answered))
            if record:
                spin_until(lambda: response.plan_id in watch.report_closed, "the bag and report closed")  # noqa: B023
                measured["bag_closed_s"] = watch.bag_closed[response.plan_id] - started
                measured["report_closed_s"] = watch.report_closed[response.plan_id] - started
                sent = watch.trajectories.get(response.plan_id, {})
                differs = bag_trajectories_differ(Path(response.bag_path), sent) if sent else "no trajectory heard"
                if differs or not watch.bag_complete[response.plan_id]:
                    print(f"bench: the bag {response.bag_path} is not complete: {differs or 'its status says so'}")
                measured["bag_checked_complete"] = float(watch.bag_complete[response.plan_id] and not differs)
            if attempt:  # the first call is the warm-up
                for key, value in measured.items():
                    times.setdefault(key, []).append(value)
                if between is not None:
                    between()
    finally:
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)
        graph.stop()
    return times


def medians(times: dict[str, list[float]]) -> dict[str, float]:
    """The median of each of :func:`plan_times`' series."""
    return {key: statistics.median(values) for key, values in times.items()}


def _vm_hwm_mb(pid: int) -> float:
    """Peak resident set size (VmHWM) of a live process, MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmHWM for process {pid}")


def peak_rss_with_cloud(cloud: np.ndarray, domain: int | None = None, namespace: str = "") -> dict[str, float]:
    """Peak RSS (MB) of the planner and of a worker that plan a scene whose forbidden cloud is ``cloud``
    (M, 3): published as a float32 PointCloud2, validated, sent to the worker in the plan scene, and planned
    for two candidates over 200 steps (graph and client in ``namespace``, "" = root)."""
    domain = domain or (os.getpid() + 53) % 100 + 1
    env = {"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    scene = builtin_scene()
    logs = Path(tempfile.mkdtemp(prefix="bench_rss_"))
    graph = LocalGraph(workers=1, log_dir=logs, planner_params=["steps:=200"], simulator_params=["engine:=fast"],
                       env=env, namespace=namespace)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = Node("bench_rss_client", namespace=namespace, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    graph.start()
    try:
        client = _publish_scene_and_wait(node, executor, cloud, np.float32, logs)
        request = PlanIncision.Request(candidates=[point_msg(p) for p in scene.candidates.points[:2]])
        future = client.call_async(request)
        started = time.monotonic()
        while not future.done():
            executor.spin_once(timeout_sec=0.1)
            if time.monotonic() - started > 600:
                raise TimeoutError(f"no answer in 600 s; logs in {logs}")
        if not future.result().success:
            raise RuntimeError(f"plan failed: {future.result().message}")
        return {"planner": _vm_hwm_mb(graph.process("planner").popen.pid),
                "worker": _vm_hwm_mb(graph.process("simulator_1").popen.pid)}
    finally:
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)
        graph.stop()

