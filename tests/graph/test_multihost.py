"""Workers on another host: the planner and the scorer in one network namespace, the simulator workers in
another, joined only by a veth pair with the test's own addresses (two hosts on one link, nothing else
reachable). DDS discovery is widened inside the namespaces only (ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET and
ROS_STATIC_PEERS naming the other side); everything else of the run stays on LOCALHOST. The answer equals the
offline plan of the same scene, as the local graph's does (tests/graph/test_graph.py).

Needs root (``ip netns add``); skipped with the reason where namespaces cannot be made. The namespaces (and
the veth pair with them) are always deleted.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest
from graph_helpers import private_domain

from incision_planner.apps.local_graph import LocalGraph
from incision_planner.core.fast import fast_rollout
from incision_planner.core.model import Outcome
from incision_planner.core.scene import builtin_scene
from incision_planner.core.search import plan_scene

pytestmark = pytest.mark.graph  # every test here starts the local graph or nodes

STEPS, DT = 1000, 0.01
TESTS = Path(__file__).resolve().parents[1]  # graph_helpers

# Run inside the planner's namespace: publish the built-in scene, wait for the remote worker, plan, print the
# answer's candidates as JSON (the test process itself is in the root namespace and cannot reach the graph).
CLIENT = f"""
import json, sys
from dataclasses import replace
sys.path.insert(0, {str(TESTS)!r})
from graph_helpers import Client
from incision_msgs_py.srv import PlanIncision
from incision_planner.core.scene import builtin_scene
import rclpy
scene = builtin_scene()
scene = replace(scene, settings=replace(scene.settings, steps={STEPS}, dt={DT}))
client = Client(int(sys.argv[1]))
client.publish_scene(scene)
client.wait_for_planner_scene(60)
client.wait_for_workers({{"/simulator_1", "/simulator_2"}}, 120)
answer = client.call(PlanIncision.Request(), timeout_s=300)
print(json.dumps({{"success": answer.success, "message": answer.message,
                  "optimal": answer.optimal_candidate_id, "workers": sorted({{s.worker for s in client.statuses}}),
                  "candidates": [[c.candidate_id, c.reason, c.f] for c in answer.candidates]}}))
client.close()
"""


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@pytest.fixture
def two_hosts() -> Iterator[tuple[str, str, str, str]]:
    """Two network namespaces joined by a veth pair: (namespace A, its address, namespace B, its address)."""
    tag = f"{os.getpid() % 10000}"
    a, b = f"ipl_a{tag}", f"ipl_b{tag}"
    subnet = 10 + os.getpid() % 200
    addr_a, addr_b = f"10.231.{subnet}.1", f"10.231.{subnet}.2"
    try:
        made = subprocess.run(["ip", "netns", "add", a], capture_output=True, text=True)
        if made.returncode != 0:
            pytest.skip(f"cannot create a network namespace here (needs root): {made.stderr.strip()}")
        _ip("netns", "add", b)
        _ip("link", "add", f"veth_a{tag}", "netns", a, "type", "veth", "peer", "name", f"veth_b{tag}", "netns", b)
        for ns, dev, addr in ((a, f"veth_a{tag}", addr_a), (b, f"veth_b{tag}", addr_b)):
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up", "multicast", "on")
            _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)  # SPDP multicast over the link
        yield a, addr_a, b, addr_b
    finally:
        for ns in (a, b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def test_workers_in_another_namespace_give_the_local_answer(two_hosts, tmp_path: Path) -> None:
    a, addr_a, b, addr_b = two_hosts
    domain = private_domain()

    def host_env(peer: str) -> dict[str, str]:
        return {"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_STATIC_PEERS": peer}

    planner_side = LocalGraph(workers=0, log_dir=tmp_path / "logs_a", env=host_env(addr_b),
                              planner_params=[f"steps:={STEPS}", f"dt:={DT}", "bag_dir:=" + str(tmp_path)],
                              simulator_params=["engine:=fast"], prefix=["ip", "netns", "exec", a])
    worker_side = LocalGraph(workers=0, log_dir=tmp_path / "logs_b", env=host_env(addr_a),
                             simulator_params=["engine:=fast"], prefix=["ip", "netns", "exec", b])
    try:
        planner_side.start()
        worker_side.start_worker("simulator_1")
        worker_side.start_worker("simulator_2")
        client = subprocess.run(["ip", "netns", "exec", a, sys.executable, "-c", CLIENT, str(domain)],
                                env={**os.environ, **host_env(addr_b)}, capture_output=True, text=True,
                                timeout=600)
        planner_side.check_alive()
        worker_side.check_alive()
    finally:
        planner_side.stop()
        worker_side.stop()
    assert client.returncode == 0, client.stderr[-3000:]
    answer = json.loads(client.stdout.strip().splitlines()[-1])
    assert answer["success"], answer["message"]
    assert answer["workers"] == ["/simulator_1", "/simulator_2"]  # only the other namespace has workers
    scene = builtin_scene()
    offline = plan_scene(replace(scene, settings=replace(scene.settings, steps=STEPS, dt=DT)),
                         rollout=fast_rollout)
    assert answer["optimal"] == offline.optimal_id
    assert [c[0] for c in answer["candidates"]] == [r.candidate_id for r in offline.candidates]
    for (_, reason, f), record in zip(answer["candidates"], offline.candidates, strict=True):
        assert Outcome(reason) is record.outcome
        if record.cost is not None:
            assert f == pytest.approx(record.cost.f, rel=1e-9)
