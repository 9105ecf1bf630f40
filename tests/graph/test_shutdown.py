"""Clean shutdown: SIGTERM (what a launch system, systemd or docker stop send) to every node mid-plan.

Each node exits 0 without a traceback, the planner's recorder (its child process) stops with it and the bag
of the plan in flight is closed. Real processes on private domains (121, 122), short plans (200 steps) on two
fast-engine workers, so that results and jobs stream through the planner when the signal comes.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import rclpy
from graph_helpers import RECORDING_ROOT, Client, graph_env, private_domain, reserved_domain
from incision_msgs_py.msg import PlannerSession, RolloutJob
from rclpy.parameter import Parameter
from test_robustness import PLANNER, SCENE, request

from incision_planner.apps.local_graph import LocalGraph, Process, executable
from incision_planner.ros.simulator_node import SimulatorNode

pytestmark = pytest.mark.graph

GRAPH_DOMAIN, SOLO_DOMAIN = reserved_domain(), reserved_domain()
PLANNER_RUNS = 10
#: the built-in grid: a plan of a few seconds, stopped at its first result
MANY = tuple(range(60))
SIMULATOR = ["engine:=fast"]
REPO = Path(__file__).resolve().parents[2]


def wait_for(condition: Callable[[], bool], timeout_s: float, what: str, client: Client | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError(what)
        if client is not None:
            client.executor.spin_once(timeout_sec=0.05)
        else:
            time.sleep(0.05)


def children(pid: int) -> list[tuple[int, str]]:
    """The live child processes of ``pid``: (pid, start time in clock ticks since boot, from /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue  # gone meanwhile
            if int(fields[1]) == pid:  # fields: state, ppid, ... starttime is the 20th after the name
                found.append((int(entry.name), fields[19]))
    return found


def alive(child: tuple[int, str]) -> bool:
    """The process is still there (not a zombie, and not another process that took its pid)."""
    try:
        fields = (Path("/proc") / str(child[0]) / "stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return False
    return fields[19] == child[1] and fields[0] != "Z"


def assert_clean_exit(process: Process | subprocess.Popen[bytes], log: str, what: str) -> None:
    popen = process.popen if isinstance(process, Process) else process
    assert popen.wait(timeout=60) == 0, f"{what} exited {popen.returncode}:\n{log[-3000:]}"
    assert "Traceback" not in log and "terminate called" not in log, f"{what}:\n{log[-3000:]}"


@dataclass
class Graph:
    graph: LocalGraph
    client: Client
    tmp: Path

    def log(self, name: str) -> str:
        return (self.graph.log_dir / f"{name}.log").read_text(errors="replace")

    def start_planner(self) -> Process:
        """A new planner process, ready and holding the (latched) scene."""
        planner = self.graph.start_node("planner", "planner", self.graph.planner_params)
        wait_for(lambda: self.log("planner").count("received /scene/") >= 3, 120, "the planner's scene", self.client)
        self.client._service_ready = False  # the previous planner's service is gone
        self.client.wait_for_service()
        return planner

    def plan_in_flight(self, record: bool = True) -> int:
        """Call a recorded plan and return once its first result came in: how many progress messages were seen."""
        before = len(self.client.progress)
        self.client.call_async(request(ids=MANY, record=record, bag_dir=str(self.tmp / "bags")))
        wait_for(lambda: len(self.client.progress) > before, 120, "a first result", self.client)
        return before


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Graph]:
    tmp = tmp_path_factory.mktemp("shutdown")
    client = Client(GRAPH_DOMAIN, "shutdown_client")
    graph = LocalGraph(workers=2, log_dir=tmp / "logs", planner_params=[*PLANNER, RECORDING_ROOT],
                       simulator_params=SIMULATOR, env=graph_env(GRAPH_DOMAIN))
    try:
        client.publish_scene(SCENE)  # latched: every planner started below gets it
        graph.start_node("simulator", "simulator_1", SIMULATOR)
        graph.start_node("simulator", "simulator_2", SIMULATOR)
        graph.start_node("scorer", "scorer", ())
        yield Graph(graph, client, tmp)
    finally:
        client.close()
        graph.stop()


def test_sigterm_of_the_planner_mid_plan_exits_0_with_its_recorder_and_a_closed_bag(live: Graph) -> None:
    for run in range(PLANNER_RUNS):
        planner = live.start_planner()
        live.plan_in_flight(record=run % 2 == 0)  # every other plan recorded: a bag open when the signal comes
        recorder = children(planner.popen.pid)
        assert recorder, "the planner has no child process (its recorder)"
        planner.popen.send_signal(signal.SIGTERM)
        assert_clean_exit(planner, live.log("planner"), f"planner, run {run}")
        assert not [c for c in recorder if alive(c)], f"run {run}: children left: {recorder}"
        live.graph.processes.remove(planner)
        planner.log.close()
    bags = [p for p in (live.tmp / "bags").iterdir() if p.is_dir()]
    assert len(bags) == (PLANNER_RUNS + 1) // 2
    for bag in bags:  # closed by the recorder on its way out: the summary (metadata.yaml) is written
        assert (bag / "metadata.yaml").is_file(), sorted(p.name for p in bag.iterdir())


def test_sigterm_of_the_recorder_mid_plan_closes_its_bag_and_the_planner_goes_on(live: Graph) -> None:
    planner = live.start_planner()
    live.plan_in_flight()
    (recorder,) = children(planner.popen.pid)
    os.kill(recorder[0], signal.SIGTERM)
    # The planner waits on its recorder (a thread of its own reaps it at once) and logs how it ended.
    ended = re.compile(r"the recorder \(\S+\) (exited with status -?\d+|was killed by signal \w+)")
    wait_for(lambda: ended.search(live.log("planner")) is not None, 60, "the planner noticing the recorder's exit")
    assert ended.search(live.log("planner")).group(1) == "exited with status 0", live.log("planner")[-2000:]
    assert planner.alive()
    planner.popen.send_signal(signal.SIGTERM)
    assert_clean_exit(planner, live.log("planner"), "planner after its recorder")
    live.graph.processes.remove(planner)
    planner.log.close()


@pytest.mark.parametrize("node", ["simulator", "scorer"])
def test_sigterm_of_a_worker_or_the_scorer_mid_plan_exits_0(live: Graph, node: str) -> None:
    process = live.graph.start_node(node, f"{node}_extra", SIMULATOR if node == "simulator" else ())
    planner = live.start_planner()
    if node == "simulator":
        live.client.wait_for_workers({"/simulator_extra"}, 120)
    live.plan_in_flight(record=False)
    time.sleep(0.5)  # a few results through it
    process.popen.send_signal(signal.SIGTERM)
    assert_clean_exit(process, live.log(f"{node}_extra"), node)
    planner.popen.send_signal(signal.SIGTERM)
    assert_clean_exit(planner, live.log("planner"), "planner")
    for p in (process, planner):
        live.graph.processes.remove(p)
        p.log.close()


def run_until(args: list[str], line: str, tmp: Path) -> tuple[subprocess.Popen[bytes], Path]:
    """Start a product executable on the solo domain; return once its output has ``line``."""
    log = tmp / f"{Path(args[0]).name}.log"
    with log.open("wb") as out:
        popen = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 env={**os.environ, **graph_env(SOLO_DOMAIN), "PYTHONUNBUFFERED": "1"})
    try:
        wait_for(lambda: re.search(line, log.read_text(errors="replace")) is not None or popen.poll() is not None,
                 120, line)
    except BaseException:
        popen.kill()
        raise
    return popen, log


@pytest.mark.parametrize("node", ["replay", "scene_publisher"])
def test_sigterm_of_the_replay_and_the_scene_publisher_exits_0(tmp_path: Path, node: str) -> None:
    if node == "replay":  # stopped while it holds its (latched) publishers
        args = [str(executable("replay")), str(REPO / "bags" / "nephrectomy_scene"), "--hold", "120"]
        ready = r"published \d+ messages"
    else:
        args = [str(executable("scene_publisher")), "--ros-args", "-p",
                f"scene:={REPO}/ros_ws/src/incision_planner/incision_planner/core/data/nephrectomy"]
        ready = r"published scene"
    popen, log = run_until(args, ready, tmp_path)
    popen.send_signal(signal.SIGTERM)
    assert_clean_exit(popen, log.read_text(errors="replace"), node)


def test_a_worker_stopped_while_a_job_waits_for_its_plan_scene_stops_at_once() -> None:
    """A job of a plan in flight whose plan scene never comes holds the rollouts thread for scene_wait_s (an hour
    here); stop() wakes it: the thread ends within stop()'s own join (else it is still alive afterwards)."""
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=private_domain())
    node = SimulatorNode(context=context, parameter_overrides=[Parameter("scene_wait_s", value=3600.0),
                                                               Parameter("engine", value="reference")])
    try:
        node._on_planner_session(PlannerSession(session_id="s", plans=["p"]))
        node._on_job(RolloutJob(plan_id="p", session_id="s", worker=node.worker, job_id=1))
        wait_for(lambda: node._busy, 30.0, "the rollouts thread never took the job")
        time.sleep(0.2)  # inside its wait for the scene
        node.stop()
        assert not node._thread.is_alive(), "the rollouts thread still waits for the plan scene after stop()"
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
