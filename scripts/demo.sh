#!/usr/bin/env bash
# What `make demo` runs: the one place to change when the demo becomes a ROS graph.
# For now the offline planner CLI on the built-in scene, writing the plan as JSON.
#   usage: scripts/demo.sh [OUT_DIR]      (default: out/demo)
set -euo pipefail
out="${1:-out/demo}"
out="${out%/}"
# shellcheck source=scripts/ros_env.sh
source "$(dirname "${BASH_SOURCE[0]}")/ros_env.sh"
mkdir -p "$out"
python -m incision_planner.cli --json "$out/plan.json"
echo "[demo] wrote $out/plan.json"
