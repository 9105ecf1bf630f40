"""Load test of the PlanIncision service: N concurrent clients for a bounded time, then figures.

    scripts/with_ros_env.sh python scripts/load.py [--clients 10] [--duration 30] [--max-calls 0]
        [--workers 2] [--engine reference|fast] [--steps 200] [--candidates 4] [--record] [--attach]
        [--namespace /or2]

Starts a graph (planner + ``--workers`` simulators + scorer, as ``make graph`` does; its logs in ``--logs``) in a
private DDS domain, or with ``--attach`` uses the graph already running in ``ROS_DOMAIN_ID``. Publishes the
built-in scene (latched), makes one warm-up call, then runs ``--clients`` clients, each a thread with its own
rclpy context and node, each calling the service again and again (small plans: ``--candidates`` points of the
paper's grid, a different subset per client, planned ``--steps`` steps) until ``--duration`` seconds have
passed or ``--max-calls`` calls were made in all. Calls still out then are waited for (at most
``--call-timeout``). Prints answered / failed counts, latency percentiles (p50, p90, p99, max), throughput,
and whether repeated calls of the same request gave bit-identical scores; exits 0 if every call was answered
successfully. Traffic stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST). ``--namespace``: the
graph's and the clients' ROS namespace.
"""

from __future__ import annotations

import argparse
import collections
import math
import os
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

import rclpy
from geometry_msgs.msg import Point
from incision_msgs_py.srv import PlanIncision
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from incision_planner.apps.local_graph import LocalGraph
from incision_planner.core.scene import builtin_scene
from incision_planner.ros import topics
from incision_planner.ros.convert import array_to_cloud, array_to_pose_array


@dataclass
class Call:
    client: int
    key: tuple[int, ...]
    latency_s: float
    success: bool
    message: str
    scores: tuple | None = None


@dataclass
class Tally:
    lock: threading.Lock = field(default_factory=threading.Lock)
    calls: list[Call] = field(default_factory=list)
    issued: int = 0

    def take_ticket(self, max_calls: int) -> bool:
        with self.lock:
            if max_calls and self.issued >= max_calls:
                return False
            self.issued += 1
            return True

    def add(self, call: Call) -> None:
        with self.lock:
            self.calls.append(call)


def score_bits(response: PlanIncision.Response) -> tuple:
    def bits(x: float) -> str:
        return "nan" if math.isnan(x) else float(x).hex()

    return tuple((s.candidate_id, s.reason, bits(s.f), bits(s.f_f), bits(s.f_delta), bits(s.f_kappa))
                 for s in response.candidates)


class Caller:
    """One client: its own context, node and executor (so the clients are independent DDS participants)."""

    def __init__(self, domain: int, name: str, namespace: str = "") -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = Node(name, namespace=namespace, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.client = self.node.create_client(PlanIncision, topics.SERVICE)

    def wait_for_service(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.client.service_is_ready():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return self.client.service_is_ready()

    def call(self, request: PlanIncision.Request, timeout_s: float) -> PlanIncision.Response | None:
        future = self.client.call_async(request)
        deadline = time.monotonic() + timeout_s
        while not future.done() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        if not future.done():
            self.client.remove_pending_request(future)
            return None
        return future.result()

    def close(self) -> None:
        self.node.destroy_node()
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)


def make_request(points: np.ndarray, ids: tuple[int, ...], record: bool) -> PlanIncision.Request:
    req = PlanIncision.Request(record=record)
    req.candidates = [Point(x=float(points[k][0]), y=float(points[k][1]), z=float(points[k][2])) for k in ids]
    return req


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--clients", type=int, default=10)
    parser.add_argument("--duration", type=float, default=30.0, help="seconds during which calls are started")
    parser.add_argument("--max-calls", type=int, default=0, help="stop after this many calls in all (0 = no limit)")
    parser.add_argument("--call-timeout", type=float, default=120.0, help="a call not answered by then failed")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--engine", default="reference", choices=("fast", "reference"))
    parser.add_argument("--steps", type=int, default=200, help="planner steps override (0 = the scene's 5000)")
    parser.add_argument("--candidates", type=int, default=4, help="grid points per call")
    parser.add_argument("--record", action="store_true", help="record every plan (bags in a temporary directory)")
    parser.add_argument("--attach", action="store_true", help="use the graph running in ROS_DOMAIN_ID")
    parser.add_argument("--domain", type=int, default=0, help="DDS domain of the graph started (0 = private)")
    parser.add_argument("--logs", type=Path, default=Path("out/load_logs"))
    parser.add_argument("--namespace", default="", help="the graph's ROS namespace, e.g. /or2 (default: root)")
    args = parser.parse_args()
    if args.clients < 1 or args.duration <= 0 or args.candidates < 1:
        parser.error("--clients, --duration and --candidates must be positive")

    if args.attach:
        domain = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    else:
        # a private domain next to this shell's own (scripts/ros_env.sh gives each a private ROS_DOMAIN_ID)
        domain = args.domain or (int(os.environ.get("ROS_DOMAIN_ID", os.getpid() % 100)) + 53) % 100 + 1
    graph = None
    if not args.attach:
        # Recorded plans go to a fresh directory, the planner's own recording root (a request may not name a
        # directory outside the root, so the calls name none).
        params = [f"bag_dir:={tempfile.mkdtemp(prefix='load_bags_')}"]
        params += [f"steps:={args.steps}"] if args.steps else []
        graph = LocalGraph(workers=args.workers, log_dir=args.logs, planner_params=params,
                           simulator_params=[f"engine:={args.engine}"],
                           env={"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                                "PYTHONFAULTHANDLER": "1"}, namespace=args.namespace)
        graph.start()
        print(f"graph: planner + {args.workers} {args.engine} worker(s) + scorer in ROS_DOMAIN_ID={domain} "
              f"(logs in {args.logs})", flush=True)
    callers: list[Caller] = []
    scene_node: Caller | None = None
    try:
        scene = builtin_scene()
        scene_node = Caller(domain, "load_scene", args.namespace)
        publishers = []
        for topic, msg in ((topics.SCENE_FORBIDDEN, array_to_cloud(scene.forbidden, scene.frame_id, dtype=np.float64)),
                           (topics.SCENE_TUMOUR, array_to_cloud(scene.tumour_cloud, scene.frame_id, dtype=np.float64)),
                           (topics.SCENE_PATH, array_to_pose_array(scene.path_poses, scene.frame_id))):
            publisher = scene_node.node.create_publisher(type(msg), topic, topics.LATCHED)
            publisher.publish(msg)
            publishers.append(publisher)
        if not scene_node.wait_for_service(120):
            print(f"load: {topics.SERVICE} not available after 120 s", file=sys.stderr)
            return 2
        points = scene.candidates.points
        k = min(args.candidates, len(points))
        # warm-up: the planner has the scene (retry while it says a topic is missing) and is compiled
        started = time.monotonic()
        while True:
            answer = scene_node.call(make_request(points, tuple(range(k)), False), args.call_timeout)
            if answer is not None and answer.success:
                break
            if time.monotonic() - started > 120 or (answer is not None and "no message received" not in answer.message):
                print(f"load: warm-up call failed: {answer.message if answer else 'no answer'}", file=sys.stderr)
                return 2
            time.sleep(0.5)
        print(f"warm-up call answered in {time.monotonic() - started:.2f} s ({k} candidates)", flush=True)

        callers = [Caller(domain, f"load_client_{c}", args.namespace) for c in range(args.clients)]
        for caller in callers:
            if not caller.wait_for_service(120):
                print("load: a client did not find the service", file=sys.stderr)
                return 2
        tally = Tally()
        deadline = time.monotonic() + args.duration

        def run(c: int) -> None:
            n = 0
            while time.monotonic() < deadline and tally.take_ticket(args.max_calls):
                ids = tuple((c * k + n * (k + 1) + j) % len(points) for j in range(k))[: k]
                ids = tuple(sorted(set(ids)))
                n += 1
                t0 = time.monotonic()
                response = callers[c].call(make_request(points, ids, args.record), args.call_timeout)
                latency = time.monotonic() - t0
                if response is None:
                    tally.add(Call(c, ids, latency, False, f"no answer within {args.call_timeout:g} s"))
                else:
                    tally.add(Call(c, ids, latency, response.success, response.message,
                                   score_bits(response) if response.success else None))

        t_start = time.monotonic()
        threads = [threading.Thread(target=run, args=(c,), daemon=True) for c in range(args.clients)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=args.duration + args.call_timeout + 30)
        wall = time.monotonic() - t_start

        calls = tally.calls
        ok = [c for c in calls if c.success]
        failed = [c for c in calls if not c.success]
        latencies = [c.latency_s for c in ok]
        reference: dict[tuple[int, ...], tuple] = {}
        mismatched = 0
        for c in ok:
            if reference.setdefault(c.key, c.scores) != c.scores:
                mismatched += 1
        print(f"\n{args.clients} clients, {args.duration:g} s, {k} candidates x {args.steps or 'scene'} steps per "
              f"call, {args.workers if graph else '?'} worker(s), engine {args.engine if graph else '?'}"
              f"{', recorded' if args.record else ''}")
        print(f"calls: {len(calls)}  answered: {len(ok)}  failed: {len(failed)}  "
              f"(same request, different scores: {mismatched})")
        print(f"latency [s]: p50 {percentile(latencies, 50):.2f}  p90 {percentile(latencies, 90):.2f}  "
              f"p99 {percentile(latencies, 99):.2f}  max {max(latencies, default=math.nan):.2f}")
        print(f"throughput: {len(ok) / wall:.2f} plans/s, {len(ok) * k / wall:.1f} rollouts/s over {wall:.1f} s")
        if failed:
            reasons = collections.Counter(c.message.split(";")[0][:120] for c in failed)
            for message, count in reasons.most_common(5):
                print(f"  failed x{count}: {message}")
        if graph is not None:
            rss = _rss_mb(graph.process("planner").popen.pid)
            print(f"planner RSS at the end: {rss:.0f} MB")
            graph.check_alive()
        return 0 if not failed and not mismatched else 1
    finally:
        for caller in callers:
            caller.close()
        if scene_node is not None:
            scene_node.close()
        if graph is not None:
            codes = graph.stop()
            if any(code != 0 for code in codes.values()):
                print(f"graph stopped with {codes} (logs in {args.logs})", file=sys.stderr)


def _rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return math.nan


if __name__ == "__main__":
    raise SystemExit(main())
