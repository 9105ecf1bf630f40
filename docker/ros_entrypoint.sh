#!/bin/bash
# Entry point of docker/Dockerfile.ros: the ROS 2 Jazzy environment and the built workspace, then the command.
set -e
# shellcheck disable=SC1091
source "/opt/ros/${ROS_DISTRO:-jazzy}/setup.bash"
# shellcheck disable=SC1091
source /ws/install/setup.bash
exec "$@"
