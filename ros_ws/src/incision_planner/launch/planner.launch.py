"""Full-ROS launch: planner + simulator workers + scorer with the YAML parameters of config/.

    ros2 launch incision_planner planner.launch.py [workers:=2]
    ros2 launch incision_planner planner.launch.py secure:=true keystore:=/path/to/keystore   (README "Security")

``secure:=true`` starts every process with SROS2 enforced (``ROS_SECURITY_ENABLE=true``,
``ROS_SECURITY_STRATEGY=Enforce``, ``ROS_SECURITY_KEYSTORE``) in its own enclave (``--enclave``), as
scripts/sros2_keystore.sh creates them for the same number of workers.

(On the pip install there is no ``ros2 launch``: ``make demo`` starts the same executables by path.)
"""

from __future__ import annotations

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from incision_planner.ros.security import enclave_path


def _nodes(context, *args, **kwargs):  # launch OpaqueFunction signature
    config = os.path.join(get_package_share_directory("incision_planner"), "config")
    workers = int(LaunchConfiguration("workers").perform(context))
    secure = LaunchConfiguration("secure").perform(context).lower() in ("true", "1", "yes")
    actions = []
    if secure:
        keystore = LaunchConfiguration("keystore").perform(context)
        if not keystore:
            raise RuntimeError("secure:=true needs keystore:=<dir> (scripts/sros2_keystore.sh creates it)")
        actions += [SetEnvironmentVariable("ROS_SECURITY_ENABLE", "true"),
                    SetEnvironmentVariable("ROS_SECURITY_STRATEGY", "Enforce"),
                    SetEnvironmentVariable("ROS_SECURITY_KEYSTORE", os.path.abspath(keystore))]

    def node(executable: str, name: str, parameters: str) -> Node:
        enclave = ["--enclave", enclave_path(executable)] if secure else []
        return Node(package="incision_planner", executable=executable, name=name, output="screen",
                    parameters=[os.path.join(config, parameters)], ros_arguments=enclave)

    actions += [node("planner", "planner", "planner.yaml"), node("scorer", "scorer", "scorer.yaml")]
    actions += [node("simulator", f"simulator_{k + 1}", "simulator.yaml") for k in range(workers)]
    return actions


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("workers", default_value="2", description="number of simulator workers"),
        DeclareLaunchArgument("secure", default_value="false",
                              description="SROS2: enforce DDS-Security with the enclaves of keystore"),
        DeclareLaunchArgument("keystore", default_value=os.environ.get("ROS_SECURITY_KEYSTORE", ""),
                              description="SROS2 keystore directory (scripts/sros2_keystore.sh)"),
        OpaqueFunction(function=_nodes),
    ])
