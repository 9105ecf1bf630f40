"""The planner's recorder takes over the planner's namespace and remapping rules (issue 22), without ROS."""

from __future__ import annotations

from incision_planner.ros.recording.process import inherited_remaps, recorder_service


def test_the_recorder_takes_over_the_planners_remapping_rules() -> None:
    argv = ["/lib/incision_planner/planner", "--ros-args", "-r", "__node:=planner_a", "-r", "__ns:=/or2",
            "--params-file", "p.yaml", "-p", "steps:=200", "-r", "scene/forbidden:=/camera/cloud",
            "--remap", "planner_a:robot_description:=/arm/description", "-r", "scorer:incision_planner/scores:=x",
            "-r", "planner_a:__ns:=/elsewhere", "--", "-r", "not/ros:=args"]
    assert inherited_remaps(argv, "planner_a") == ["-r", "scene/forbidden:=/camera/cloud",
                                                   "-r", "robot_description:=/arm/description"]
    assert inherited_remaps(["planner"], "planner") == []  # no --ros-args: nothing to pass on


def test_the_recorders_service_resolves_in_the_planners_namespace() -> None:
    assert recorder_service("planner") == "planner_recorder/record"  # relative: /or2/planner_recorder/record in /or2
