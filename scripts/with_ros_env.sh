#!/usr/bin/env bash
# Run one command in the repository's ROS environment (scripts/ros_env.sh), e.g.
#   scripts/with_ros_env.sh pytest tests
#   scripts/with_ros_env.sh ros_ws/install/incision_planner/lib/incision_planner/planner
# exec, so the command is this process: signals (SIGINT/SIGTERM) reach it directly and $! is its PID.
set -euo pipefail
if [[ $# -eq 0 ]]; then
    echo "usage: $0 COMMAND [ARG...]" >&2
    exit 2
fi
# shellcheck source=scripts/ros_env.sh
source "$(dirname "${BASH_SOURCE[0]}")/ros_env.sh"
exec "$@"
