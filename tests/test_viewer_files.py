"""The viewers' files of a plan bag (issue 23): the viewing launch file (run with test_security's stand-ins for
launch / launch_ros, not in the PyPI wheels), the RViz config and the Foxglove layout name the bag's topics as the
topic table has them, latched ones read Transient Local."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from incision_msgs_py.msg import CandidateScore, PlanResult
from test_security import Context, Recorded, load_launch_file

from incision_planner.ros import topics

PACKAGE = Path(__file__).resolve().parent.parent / "ros_ws" / "src" / "incision_planner"
LAUNCH_FILE = PACKAGE / "launch" / "view_bag.launch.py"
RVIZ = PACKAGE / "config" / "view_plan.rviz"
FOXGLOVE = PACKAGE / "config" / "foxglove_plan_layout.json"
MARKER_TOPICS = {topics.bag_topic(t.name) for t in topics.TOPICS
                 if t.view and topics.type_name(t) == "visualization_msgs/msg/MarkerArray"}


def launched(monkeypatch: pytest.MonkeyPatch, **arguments: str) -> list[Recorded]:
    module = load_launch_file(monkeypatch, LAUNCH_FILE, ("ExecuteProcess",))
    (entities,) = module.generate_launch_description().args
    defaults = {a.args[0]: a.kwargs["default_value"] for a in entities if "default_value" in a.kwargs}
    (opaque,) = [a for a in entities if "function" in a.kwargs]
    return opaque.kwargs["function"](Context({**defaults, **arguments}))


def test_the_launch_file_plays_the_view_topics_to_rviz_and_nothing_else_publishes_tf(monkeypatch, tmp_path) -> None:
    actions = launched(monkeypatch, bag=str(tmp_path / "plan_1"))
    (play,) = [a for a in actions if "cmd" in a.kwargs]
    command = play.kwargs["cmd"]
    assert command[:5] == ["ros2", "bag", "play", str(tmp_path / "plan_1"), "--clock"]
    played = command[command.index("--topics") + 1:]
    assert played == list(topics.VIEW_TOPICS)
    assert {topics.TF, topics.TF_STATIC, "/robot_description"} | MARKER_TOPICS <= set(played)
    nodes = [a.kwargs for a in actions if "executable" in a.kwargs]
    assert [(n["package"], n["executable"]) for n in nodes] == [("rviz2", "rviz2")]  # no robot_state_publisher
    assert nodes[0]["arguments"] == ["-d", "/share/incision_planner/config/view_plan.rviz"] and RVIZ.is_file()
    assert nodes[0]["parameters"] == [{"use_sim_time": True}]  # on the bag's clock
    assert len(launched(monkeypatch, bag="b", rviz="false")) == 1


def test_the_launch_file_needs_a_bag(monkeypatch) -> None:
    with pytest.raises(RuntimeError, match="bag:="):
        launched(monkeypatch)


def test_the_rviz_config_reads_the_latched_topics_transient_local() -> None:
    config = yaml.safe_load(RVIZ.read_text())["Visualization Manager"]
    assert config["Global Options"]["Fixed Frame"] == "base_link"
    displays = {d["Class"]: d for d in config["Displays"]}
    robot = displays["rviz_default_plugins/RobotModel"]
    assert robot["Description Source"] == "Topic"
    assert robot["Description Topic"]["Value"] == "/robot_description"
    assert robot["Description Topic"]["Durability Policy"] == "Transient Local"
    markers = [d for d in config["Displays"] if d["Class"] == "rviz_default_plugins/MarkerArray"]
    assert {d["Topic"]["Value"] for d in markers} == MARKER_TOPICS
    assert {d["Topic"]["Durability Policy"] for d in markers} == {"Transient Local"}


def test_the_foxglove_layout_shows_the_arm_the_markers_and_f_per_candidate() -> None:
    layout = json.loads(FOXGLOVE.read_text())
    panels = layout["configById"]
    assert {layout["layout"]["first"], layout["layout"]["second"]} == set(panels)
    (scene,) = [p for name, p in panels.items() if name.startswith("3D!")]
    (urdf,) = [layer for layer in scene["layers"].values() if layer["layerId"] == "foxglove.Urdf"]
    assert (urdf["sourceType"], urdf["topic"]) == ("topic", "/robot_description")
    assert set(scene["topics"]) == MARKER_TOPICS and scene["followTf"] == "base_link"
    (plot,) = [p for name, p in panels.items() if name.startswith("Plot!")]
    (path,) = plot["paths"]
    topic, _, field = path["value"].partition(".")
    assert topic == topics.bag_topic(topics.PLAN_RESULT) and plot["xAxisVal"] == "index"
    sequence, _, value = field.partition("[:].")  # candidates[:].f: a field of every CandidateScore
    assert sequence in PlanResult.get_fields_and_field_types() and value in CandidateScore.get_fields_and_field_types()
