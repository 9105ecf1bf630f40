"""A plan bag cut in half (a copy truncated as a killed writer or a full disk leaves it): ``rescore`` and ``replay``
answer with one line that names the bag and the command that repairs it, never a traceback, and that command,
run as printed, repairs it."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from incision_msgs_py.msg import PlanScene, RolloutResult
from sensor_msgs.msg import PointCloud2

from incision_planner.bag.reader import bag_info
from incision_planner.bag.writer import BagWriter
from incision_planner.ros import topics

pytestmark = pytest.mark.graph  # runs the product's executables as subprocesses

START_NS = 1_767_225_600_000_000_000


def cut_plan_bag(tmp_path: Path) -> Path:
    """A plan bag (a scene cloud, the plan scene, rollout results over several chunks), closed, then a copy of
    it truncated to half its length."""
    whole = tmp_path / "plan_whole"
    with BagWriter(whole, chunk_size=4096) as bag:
        forbidden, scene, results = (topics.bag_topic(t) for t in (topics.SCENE_FORBIDDEN, topics.PLAN_SCENE,
                                                                     topics.RESULTS))
        bag.add_topic(forbidden, "sensor_msgs/msg/PointCloud2", latched=True)
        bag.add_topic(scene, "incision_msgs_py/msg/PlanScene", latched=True)
        bag.add_topic(results, "incision_msgs_py/msg/RolloutResult")
        bag.write_message(forbidden, PointCloud2(width=0, height=1), START_NS)
        bag.write_message(scene, PlanScene(plan_id="plan_cut", candidate_count=40), START_NS + 1)
        for k in range(40):
            result = RolloutResult(plan_id="plan_cut", candidate_id=k, steps_done=500)
            result.set_values = [float(v) for v in range(500)]
            bag.write_message(results, result, START_NS + 2 + k)
    cut = tmp_path / "plan_cut"
    cut.mkdir()
    data = (whole / "plan_whole_0.mcap").read_bytes()
    (cut / "plan_cut_0.mcap").write_bytes(data[: len(data) // 2])
    (cut / "metadata.yaml").write_bytes((whole / "metadata.yaml").read_bytes())
    assert not bag_info(cut).complete
    return cut


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})


def repair_command_in(line: str) -> list[str]:
    """The command the line names between backticks."""
    found = re.search(r"`([^`]+)`", line)
    assert found, f"no command in {line!r}"
    return shlex.split(found.group(1))


@pytest.mark.parametrize("program", [("-m", "incision_planner.apps.rescore"),
                                     ("-m", "incision_planner.ros.replay_node", "--scene")],
                         ids=["rescore", "replay"])
def test_a_cut_bag_gets_one_line_naming_it_and_its_repair(tmp_path: Path, program: tuple[str, ...]) -> None:
    cut = cut_plan_bag(tmp_path)
    done = run(*program[:2], str(cut), *program[2:])
    assert done.returncode != 0
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, done.stderr
    assert "Traceback" not in done.stderr + done.stdout
    assert str(cut) in lines[0] and "incomplete" in lines[0]
    command = repair_command_in(lines[0])
    assert command[:3] == ["python", "-m", "incision_planner.bag.recover"]
    repaired = run(*command[1:])  # the command as printed, with this interpreter
    assert repaired.returncode == 0, repaired.stderr
    recovered = tmp_path / "plan_cut_recovered"
    assert bag_info(recovered).complete and bag_info(recovered).message_count > 0
