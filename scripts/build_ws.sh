#!/usr/bin/env bash
# Build the colcon workspace ros_ws/ against the venv's ROS 2 Jazzy (an ament prefix).
#   usage: scripts/build_ws.sh [extra colcon build args, e.g. --packages-select incision_msgs_py]
set -euo pipefail
# Not the workspace's own install/: building on top of a sourced copy of itself confuses colcon.
export INCISION_ENV_SKIP_INSTALL=1
# shellcheck source=scripts/ros_env.sh
source "$(dirname "${BASH_SOURCE[0]}")/ros_env.sh"
cd "$INCISION_ROOT/ros_ws"
# --base-paths src: only our packages (never crawl the venv). Python3_EXECUTABLE: the venv's interpreter,
# whose numpy the rosidl Python typesupport is compiled against (not Debian's /usr/bin/python3).
colcon build --base-paths src "$@" \
    --cmake-args -DPython3_EXECUTABLE="$INCISION_VENV/bin/python" -DBUILD_TESTING=OFF
