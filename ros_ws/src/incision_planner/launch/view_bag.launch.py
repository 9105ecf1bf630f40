"""Full-ROS viewing of a recorded plan: play its bag to RViz.

    ros2 launch incision_planner view_bag.launch.py bag:=<bag_dir> [rate:=1.0] [rviz:=true]

Plays the bag's viewing topics (``topics.VIEW_TOPICS``: the robot description, the joint states, ``/tf`` and
``/tf_static``, the markers) with its clock, and starts RViz with config/view_plan.rviz on that clock. The bag
carries its own ``/tf`` and ``/robot_description``: nothing else here publishes either (no robot_state_publisher).
Needs rosbag2 (``ros2 bag``) and rviz2; on the pip install open the bag's ``.mcap`` in Foxglove instead (README).
"""

from __future__ import annotations

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from incision_planner.ros.topics import VIEW_TOPICS


def _actions(context, *args, **kwargs):  # launch OpaqueFunction signature
    bag = LaunchConfiguration("bag").perform(context)
    if not bag:
        raise RuntimeError("bag:=<bag directory> is required (a plan's bag, e.g. plans/plan_...)")
    rate = LaunchConfiguration("rate").perform(context)
    play = ExecuteProcess(cmd=["ros2", "bag", "play", os.path.abspath(bag), "--clock", "--rate", rate,
                               "--topics", *VIEW_TOPICS], output="screen")
    actions = [play]
    if LaunchConfiguration("rviz").perform(context).lower() in ("true", "1", "yes"):
        config = os.path.join(get_package_share_directory("incision_planner"), "config", "view_plan.rviz")
        actions.append(Node(package="rviz2", executable="rviz2", name="rviz", arguments=["-d", config],
                            parameters=[{"use_sim_time": True}], output="screen"))
    return actions


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("bag", default_value="", description="the plan bag's directory"),
        DeclareLaunchArgument("rate", default_value="1.0", description="playback rate factor"),
        DeclareLaunchArgument("rviz", default_value="true", description="start RViz with config/view_plan.rviz"),
        OpaqueFunction(function=_actions),
    ])
