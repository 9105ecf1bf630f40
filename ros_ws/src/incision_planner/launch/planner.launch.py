"""Full-ROS launch: planner + simulator workers + scorer with the YAML parameters of config/.

    ros2 launch incision_planner planner.launch.py [workers:=2]

(On the pip install there is no ``ros2 launch``: ``make demo`` starts the same executables by path.)
"""

from __future__ import annotations

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _nodes(context, *args, **kwargs):  # launch OpaqueFunction signature
    config = os.path.join(get_package_share_directory("incision_planner"), "config")
    workers = int(LaunchConfiguration("workers").perform(context))
    nodes = [
        Node(package="incision_planner", executable="planner", name="planner", output="screen",
             parameters=[os.path.join(config, "planner.yaml")]),
        Node(package="incision_planner", executable="scorer", name="scorer", output="screen",
             parameters=[os.path.join(config, "scorer.yaml")]),
    ]
    for k in range(workers):
        nodes.append(Node(package="incision_planner", executable="simulator", name=f"simulator_{k + 1}",
                          output="screen", parameters=[os.path.join(config, "simulator.yaml")]))
    return nodes


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("workers", default_value="2", description="number of simulator workers"),
        OpaqueFunction(function=_nodes),
    ])
