"""Test helpers: a private DDS domain per graph, an in-process rclpy client, the built-in scene as messages."""

from __future__ import annotations

import os
import tempfile
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import rclpy
from dds_domains import private_domain, reserved_domain  # noqa: F401  (the graphs' domains: re-exported)
from geometry_msgs.msg import PoseArray
from incision_msgs_py.msg import PlanProgress, RecordingStatus, WorkerStatus
from incision_msgs_py.srv import PlanIncision
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2

from incision_planner.core.model import Scene
from incision_planner.ros import topics
from incision_planner.ros.convert import array_to_cloud, array_to_pose_array

# The test graphs' recording root: the temporary directory, so that the requests' bag_dir (a pytest tmp_path,
# absolute) names a directory inside it, as the planner's bag_dir policy requires.
RECORDING_ROOT = f"bag_dir:={os.path.realpath(tempfile.gettempdir())}"


def graph_env(domain: int) -> dict[str, str]:
    return {"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


class BackgroundNode:
    """An rclpy node in its own context and domain (and ``namespace``: the graph's names resolve in it), spun on a
    thread of its own once :meth:`start` is called (after the subclass made its publishers and subscriptions): a
    stand-in for a graph process in this one."""

    def __init__(self, domain: int, name: str, namespace: str = "") -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = Node(name, namespace=namespace, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # shutdown
            pass

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=5)


class Client:
    """An rclpy node in its own context and domain: publishes the scene (latched), calls the service; in
    ``namespace``, it talks to the graph of that namespace."""

    def __init__(self, domain: int, name: str = "test_client", namespace: str = "") -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = Node(name, namespace=namespace, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._publishers: dict[str, Any] = {}
        self.progress: list[PlanProgress] = []
        self.node.create_subscription(PlanProgress, topics.PROGRESS, self.progress.append, topics.STREAM)
        self.client = self.node.create_client(PlanIncision, topics.SERVICE)
        self._service_ready = False
        self.statuses: list[WorkerStatus] = []
        self.node.create_subscription(WorkerStatus, topics.WORKER_STATUS, self.statuses.append, topics.HEARTBEAT)
        self.recordings: list[RecordingStatus] = []
        self.node.create_subscription(RecordingStatus, topics.RECORDING, self.recordings.append,
                                      topics.PLAN_SCENE_QOS)

    def publish(self, topic: str, msg: Any) -> None:
        if topic not in self._publishers:
            self._publishers[topic] = self.node.create_publisher(type(msg), topic, topics.LATCHED)
        self._publishers[topic].publish(msg)

    def publish_scene(self, scene: Scene, dtype: Any = np.float64) -> dict[str, Any]:
        msgs: dict[str, PointCloud2 | PoseArray] = {
            topics.SCENE_FORBIDDEN: array_to_cloud(scene.forbidden, scene.frame_id, dtype=dtype),
            topics.SCENE_TUMOUR: array_to_cloud(scene.tumour_cloud, scene.frame_id, dtype=dtype),
            topics.SCENE_PATH: array_to_pose_array(scene.path_poses, scene.frame_id),
        }
        for topic, msg in msgs.items():
            self.publish(topic, msg)
        return msgs

    def spin_until(self, condition: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return condition()

    def wait_for_service(self, timeout_s: float = 60.0) -> None:
        if self._service_ready:
            return
        if not self.spin_until(lambda: self.client.service_is_ready(), timeout_s):
            raise TimeoutError(f"{topics.SERVICE} not available after {timeout_s} s")
        # service_is_ready() means the request topic matched; the reply path may match a moment later, and a
        # request sent in between can go unanswered (seen here with Fast DDS): give discovery a moment.
        self.spin_until(lambda: False, 1.0)
        self._service_ready = True

    def wait_for_workers(self, names: set[str], timeout_s: float = 60.0) -> None:
        """Until every named worker has sent a heartbeat that names a planner session (they take seconds to import
        and warm up). A worker's first heartbeat may come before it has heard of the planner's session, and the
        planner hands jobs only to workers that serve it: a call made then may run without the new worker."""
        def serving() -> set[str]:
            return {s.worker for s in self.statuses if s.session_id}

        if not self.spin_until(lambda: names <= serving(), timeout_s):
            raise TimeoutError(f"workers {names - serving()} not serving a planner session after {timeout_s} s")

    def wait_for_planner_scene(self, timeout_s: float = 30.0) -> None:
        """Until every latched scene publisher has matched the planner's subscriptions."""
        ok = self.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in self._publishers.values()),
                             timeout_s)
        if not ok:
            raise TimeoutError("the planner did not subscribe to the scene topics")
        time.sleep(0.5)  # delivery of the latched samples after matching

    def call_async(self, request: PlanIncision.Request | None = None) -> Any:
        self.wait_for_service()
        return self.client.call_async(request or PlanIncision.Request())

    def call(self, request: PlanIncision.Request | None = None, timeout_s: float = 600.0) -> PlanIncision.Response:
        future = self.call_async(request)
        if not self.spin_until(future.done, timeout_s):
            raise TimeoutError(f"no answer within {timeout_s} s")
        return future.result()

    def wait_for_recording(self, plan_id: str, timeout_s: float = 300.0) -> RecordingStatus:
        """Until the recorder says the plan's bag and report are closed (they close after the answer): that
        status."""
        def closed() -> RecordingStatus | None:
            return next((s for s in self.recordings if s.plan_id == plan_id and s.bag_closed and s.report_closed),
                        None)

        if not self.spin_until(lambda: closed() is not None, timeout_s):
            raise TimeoutError(f"plan {plan_id}: bag and report not closed after {timeout_s} s")
        status = closed()
        assert status is not None
        return status

    def close(self) -> None:
        self.node.destroy_node()
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)
