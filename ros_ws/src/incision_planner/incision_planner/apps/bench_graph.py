"""The built-in scene's plan timed through the ROS graph (for scripts/bench.py): planner + N workers + scorer.

Starts the graph in a private domain, publishes the built-in scene, makes one untimed call (the workers load
their compiled kernels and the DDS endpoints match), then times ``repeats`` calls and returns the median of
the planning time the planner reports (from the request's arrival to its answer).
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from incision_msgs_py.srv import PlanIncision
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from ..core.scene import builtin_scene
from ..ros import topics
from ..ros.convert import array_to_cloud, array_to_pose_array
from ..ros.messages import point_msg
from .local_graph import LocalGraph


def _publish_scene_and_wait(node: Node, executor: SingleThreadedExecutor, forbidden: np.ndarray, dtype: type,
                            logs: Path) -> Any:
    """Publish the built-in scene (with ``forbidden`` (M, 3) as its cloud, x/y/z as ``dtype``) latched, and wait
    until the planner has subscribed and its service is up; returns the PlanIncision client. The publishers
    live as long as ``node``."""
    scene = builtin_scene()
    publishers = []
    for topic, msg in ((topics.SCENE_FORBIDDEN, array_to_cloud(forbidden, scene.frame_id, dtype=dtype)),
                       (topics.SCENE_TUMOUR, array_to_cloud(scene.tumour_cloud, scene.frame_id, dtype=dtype)),
                       (topics.SCENE_PATH, array_to_pose_array(scene.path_poses, scene.frame_id))):
        publisher = node.create_publisher(type(msg), topic, topics.LATCHED)
        publisher.publish(msg)
        publishers.append(publisher)
    client = node.create_client(PlanIncision, topics.SERVICE)
    deadline = time.monotonic() + 120
    while not (client.service_is_ready() and all(p.get_subscription_count() for p in publishers)):
        executor.spin_once(timeout_sec=0.1)
        if time.monotonic() > deadline:
            raise TimeoutError(f"graph not ready; logs in {logs}")
    return client


def plan_times(workers: int, repeats: int = 3, domain: int | None = None) -> dict[str, list[float]]:
    """``{"planning_s": [...], "call_s": [...]}`` of ``repeats`` plans of the 60-candidate built-in scene."""
    domain = domain or (os.getpid() + 17 * workers) % 100 + 1
    env = {"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    scene = builtin_scene()
    logs = Path(tempfile.mkdtemp(prefix=f"bench_graph_{workers}_"))
    graph = LocalGraph(workers=workers, log_dir=logs, simulator_params=["engine:=fast"], env=env)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = Node("bench_client", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    times: dict[str, list[float]] = {"planning_s": [], "call_s": []}
    graph.start()
    try:
        client = _publish_scene_and_wait(node, executor, scene.forbidden, np.float64, logs)
        time.sleep(1.0)
        for attempt in range(repeats + 1):
            started = time.monotonic()
            future = client.call_async(PlanIncision.Request())
            while not future.done():
                executor.spin_once(timeout_sec=0.1)
                if time.monotonic() - started > 900:
                    raise TimeoutError(f"no answer in 900 s; logs in {logs}")
            response = future.result()
            if not response.success:
                raise RuntimeError(f"plan failed: {response.message}")
            if attempt:  # the first call is the warm-up
                times["call_s"].append(time.monotonic() - started)
                times["planning_s"].append(response.planning_time_s)
    finally:
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)
        graph.stop()
    return times


def plan_wall_time(workers: int) -> float:
    """Median planning time (s) of the 60-candidate built-in plan through the graph with ``workers`` workers."""
    return statistics.median(plan_times(workers)["planning_s"])


def _vm_hwm_mb(pid: int) -> float:
    """Peak resident set size (VmHWM) of a live process, MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmHWM for process {pid}")


def peak_rss_with_cloud(cloud: np.ndarray, domain: int | None = None) -> dict[str, float]:
    """Peak RSS (MB) of the planner and of a worker that plan a scene whose forbidden cloud is ``cloud``
    (M, 3): published as a float32 PointCloud2, validated, sent to the worker in the plan scene, and planned
    for two candidates over 200 steps."""
    domain = domain or (os.getpid() + 53) % 100 + 1
    env = {"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    scene = builtin_scene()
    logs = Path(tempfile.mkdtemp(prefix="bench_rss_"))
    graph = LocalGraph(workers=1, log_dir=logs, planner_params=["steps:=200"], simulator_params=["engine:=fast"],
                       env=env)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = Node("bench_rss_client", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    graph.start()
    try:
        client = _publish_scene_and_wait(node, executor, cloud, np.float32, logs)
        time.sleep(2.0)  # the 1M-point cloud takes a moment to arrive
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

