"""Full-ROS launch: planner + simulator workers + scorer with the YAML parameters of config/.

    ros2 launch incision_planner planner.launch.py [workers:=2] [namespace:=/or2] [params_file:=my.yaml]
                                                   [log_level:=info]
    ros2 launch incision_planner planner.launch.py secure:=true keystore:=/path/to/keystore   (README "Security")

``namespace`` puts every node (and the planner's recorder) and every name of the graph under it; the YAML files
are keyed ``/**/planner:`` etc., so they apply in any namespace. ``params_file`` is applied to every node after
config/ (its keys pick the nodes: ``/**/planner:``, ``/**:``). ``secure:=true`` starts every process with SROS2
enforced (``ROS_SECURITY_ENABLE=true``, ``ROS_SECURITY_STRATEGY=Enforce``, ``ROS_SECURITY_KEYSTORE``) in its own
enclave (``--enclave``, under the namespace), as scripts/sros2_keystore.sh creates them. (On the pip install there
is no ``ros2 launch``: ``make demo`` / ``make graph NAMESPACE=...`` start the same executables by path.)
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
    namespace = LaunchConfiguration("namespace").perform(context)
    params_file = LaunchConfiguration("params_file").perform(context)
    log_level = LaunchConfiguration("log_level").perform(context)
    # The namespace the nodes end up in: a relative one (or none) goes under a PushRosNamespace around this file.
    pushed = context.launch_configurations.get("ros_namespace", "")
    full_namespace = namespace if namespace.startswith("/") else \
        "/" + "/".join(part.strip("/") for part in (pushed, namespace) if part.strip("/"))
    actions = []
    if secure:
        keystore = LaunchConfiguration("keystore").perform(context)
        if not keystore:
            raise RuntimeError("secure:=true needs keystore:=<dir> (scripts/sros2_keystore.sh creates it)")
        actions += [SetEnvironmentVariable("ROS_SECURITY_ENABLE", "true"),
                    SetEnvironmentVariable("ROS_SECURITY_STRATEGY", "Enforce"),
                    SetEnvironmentVariable("ROS_SECURITY_KEYSTORE", os.path.abspath(keystore))]

    def node(executable: str, name: str, parameters: str) -> Node:
        ros_arguments = ["--log-level", log_level]
        if secure:
            ros_arguments += ["--enclave", enclave_path(executable, full_namespace)]
        files = [os.path.join(config, parameters)] + ([os.path.abspath(params_file)] if params_file else [])
        return Node(package="incision_planner", executable=executable, name=name, namespace=namespace or None,
                    output="screen", parameters=files, ros_arguments=ros_arguments)

    actions += [node("planner", "planner", "planner.yaml"), node("scorer", "scorer", "scorer.yaml")]
    actions += [node("simulator", f"simulator_{k + 1}", "simulator.yaml") for k in range(workers)]
    return actions


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("workers", default_value="2", description="number of simulator workers"),
        DeclareLaunchArgument("namespace", default_value="",
                              description="ROS namespace of the whole graph, e.g. /or2 (default: the root)"),
        DeclareLaunchArgument("params_file", default_value="",
                              description="a YAML parameter file applied to every node after config/'s"),
        DeclareLaunchArgument("log_level", default_value="info",
                              description="every node's log level (debug, info, warn, error, fatal)"),
        DeclareLaunchArgument("secure", default_value="false",
                              description="SROS2: enforce DDS-Security with the enclaves of keystore"),
        DeclareLaunchArgument("keystore", default_value=os.environ.get("ROS_SECURITY_KEYSTORE", ""),
                              description="SROS2 keystore directory (scripts/sros2_keystore.sh)"),
        OpaqueFunction(function=_nodes),
    ])
