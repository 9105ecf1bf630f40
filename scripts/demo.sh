#!/usr/bin/env bash
# What `make demo` runs: the ROS graph (planner + 2 simulators + scorer) on the built-in nephrectomy scene,
# replayed from bags/nephrectomy_scene; writes OUT/plan.json and the plan's bag under OUT/bag/.
#   usage: scripts/demo.sh [OUT_DIR] [demo.py options]      (default: out/demo)
set -euo pipefail
out="${1:-out/demo}"
out="${out%/}"
shift || true
# shellcheck source=scripts/ros_env.sh
source "$(dirname "${BASH_SOURCE[0]}")/ros_env.sh"
exec python "$(dirname "${BASH_SOURCE[0]}")/demo.py" "$out" "$@"
