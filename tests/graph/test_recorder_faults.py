"""A recorder killed (SIGKILL) mid-plan costs seconds: the planner notices its exit at once, says the plan's bag is
torn and how to repair it, restarts it; the next recorded call is answered within its planning time and a few
seconds, recorded by the restarted recorder (with the scene the planner holds, whose publisher is gone) or
saying why not; and a recorded goal cancelled while the recorder restarts ends within seconds.

The deadlines are those of the waiting (generous: the behaviour they guard against took minutes)."""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

import pytest
from action_msgs.msg import GoalStatus
from graph_helpers import RECORDING_ROOT, Client, graph_env, private_domain
from incision_msgs_py.action import PlanIncision as PlanIncisionAction
from incision_msgs_py.srv import PlanIncision
from rclpy.action import ActionClient

from incision_planner.apps.local_graph import LocalGraph, executable
from incision_planner.bag.reader import bag_info
from incision_planner.ros import topics
from incision_planner.ros.recording.process import NODE_MODULE

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parents[2]
SCENE_BAG = ROOT / "bags" / "nephrectomy_scene"
#: s; what a recorded call may take beyond the planning time it reports, and a cancel at most
SLACK_S = 5.0


def recorder_pid(planner_pid: int) -> int | None:
    """The planner's recorder process (its child running the recorder node), if one is running."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        parent = int(stat.rsplit(")", 1)[1].split()[1])
        if parent == planner_pid and NODE_MODULE.encode() in cmdline and stat.rsplit(")", 1)[1].split()[0] != "Z":
            return int(entry.name)
    return None


def kill_recorder(client: Client, planner_pid: int) -> int:
    """SIGKILL the planner's recorder (once it runs); its pid."""
    found: list[int] = []

    def running() -> bool:
        pid = recorder_pid(planner_pid)
        if pid is not None:
            found.append(pid)
        return bool(found)

    assert client.spin_until(running, 60.0), "the planner's recorder is not running"
    os.kill(found[0], signal.SIGKILL)
    return found[0]


def test_a_killed_recorder_costs_seconds(tmp_path: Path) -> None:
    domain = private_domain()
    graph = LocalGraph(workers=1, log_dir=tmp_path / "logs", planner_params=["steps:=1500", RECORDING_ROOT],
                       env=graph_env(domain))
    graph.start()
    client = Client(domain)
    bags = str(tmp_path / "bags")
    try:
        planner = graph.process("planner").popen.pid
        client.wait_for_workers({"/simulator_1"})
        played = subprocess.run([str(executable("replay")), str(SCENE_BAG), "--wait-scene", "120"],
                                env={**os.environ, **graph_env(domain)}, capture_output=True, text=True, timeout=300)
        assert played.returncode == 0, played.stderr  # the scene's publisher is gone from here on

        # 1. killed mid-plan: the plan answers, its bag is said torn, with the command that repairs it
        future = client.call_async(PlanIncision.Request(record=True, bag_dir=bags))
        assert client.spin_until(lambda: bool(client.progress), 300.0), "no progress of the first plan"
        killed = kill_recorder(client, planner)
        assert client.spin_until(future.done, 600.0)
        first = future.result()
        assert first.success, first.message

        def torn() -> list:
            return [s for s in client.recordings if s.plan_id == first.plan_id and s.bag_closed]

        assert client.spin_until(lambda: bool(torn()), 30.0), "the first plan's bag was never said closed"
        assert not torn()[0].bag_complete and "SIGKILL" in torn()[0].message
        assert f"python -m incision_planner.bag.recover {first.bag_path}" in torn()[0].message

        # 2. the next recorded call: answered within its planning time and a few seconds, by a restarted recorder
        future = client.call_async(PlanIncision.Request(record=True, bag_dir=bags))
        assert client.spin_until(future.done, first.planning_time_s * 2 + SLACK_S), "the next recorded call stalled"
        second = future.result()
        assert second.success, second.message
        assert recorder_pid(planner) not in (None, killed)
        if "not recorded:" in second.message:
            assert not second.bag_path
        else:
            closed = client.wait_for_recording(second.plan_id)
            assert closed.bag_complete, closed.message
            counts = {t.name: t.message_count for t in bag_info(second.bag_path).topics}
            assert counts[topics.bag_topic(topics.SCENE_FORBIDDEN)] == 1  # the planner's copy: its publisher left
            assert counts[topics.bag_topic(topics.SCENE_PATH)] == 1

        # 3. a recorded goal sent as the recorder dies again, cancelled at once: it ends within seconds
        action = ActionClient(client.node, PlanIncisionAction, topics.ACTION)
        assert client.spin_until(action.server_is_ready, 60.0)
        kill_recorder(client, planner)
        sent = action.send_goal_async(PlanIncisionAction.Goal(record=True, bag_dir=bags))
        assert client.spin_until(sent.done, 60.0) and sent.result().accepted
        result = sent.result().get_result_async()
        sent.result().cancel_goal_async()
        assert client.spin_until(result.done, SLACK_S), "the cancel was not answered within 5 s"
        assert result.result().status == GoalStatus.STATUS_CANCELED, result.result().result.message
        graph.check_alive()
    finally:
        client.close()
        codes = graph.stop()
    assert codes["planner"] == 0, f"planner exited {codes['planner']}: {tmp_path / 'logs'}"
