# shellcheck shell=bash
# The one place that defines the ROS environment of this repository. Source it (do not execute it):
#
#   source scripts/ros_env.sh          # interactive shell, Makefile recipes, CI, demo, tests
#
# It puts the venv (an ament prefix: ROS 2 Jazzy from PyPI wheels) first on PATH and in AMENT_PREFIX_PATH,
# sources the colcon workspace ros_ws/install if it has been built, and isolates DDS traffic to this machine
# and to a private domain. Safe under `set -euo pipefail` and leaves the caller's shell options unchanged.
#
# Variables read:
#   INCISION_VENV                 the venv (default: <repo>/.venv)
#   INCISION_ENV_SKIP_INSTALL=1   do not source ros_ws/install (used while building it)
#   ROS_DOMAIN_ID                 kept if set; else a private one in 1..100 derived from the shell's PID

INCISION_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
INCISION_VENV="${INCISION_VENV:-$INCISION_ROOT/.venv}"
export INCISION_ROOT INCISION_VENV

# Prepend $2 to the colon-separated variable named $1 unless it is already in it.
_incision_prepend() {
    local current="${!1:-}"
    case ":$current:" in
        *":$2:"*) ;;
        *) export "$1=$2${current:+:$current}" ;;
    esac
}

# The venv's bin first: its python, colcon, ruff and pytest; CMake also derives the prefix <venv> from it.
export VIRTUAL_ENV="$INCISION_VENV"
_incision_prepend PATH "$INCISION_VENV/bin"

if [[ "${INCISION_ENV_SKIP_INSTALL:-0}" != 1 && -f "$INCISION_ROOT/ros_ws/install/setup.bash" ]]; then
    # colcon's setup files are not `set -u` safe (COLCON_TRACE unbound): relax -u just around them.
    case $- in *u*) _incision_had_u=1 ;; *) _incision_had_u=0 ;; esac
    set +u
    # shellcheck disable=SC1091
    source "$INCISION_ROOT/ros_ws/install/setup.bash"
    if [[ $_incision_had_u == 1 ]]; then set -u; fi
    unset _incision_had_u
fi

# install/setup.bash does not add the venv; ament_index_python and the rosidl cmake build both need it.
# Appended, so workspace packages overlay the venv's.
case ":${AMENT_PREFIX_PATH:-}:" in
    *":$INCISION_VENV:"*) ;;
    *) export AMENT_PREFIX_PATH="${AMENT_PREFIX_PATH:+$AMENT_PREFIX_PATH:}$INCISION_VENV" ;;
esac
case ":${CMAKE_PREFIX_PATH:-}:" in
    *":$INCISION_VENV:"*) ;;
    *) export CMAKE_PREFIX_PATH="${CMAKE_PREFIX_PATH:+$CMAKE_PREFIX_PATH:}$INCISION_VENV" ;;
esac
unset -f _incision_prepend

# Always: with Fast DDS defaults, discovery multicast leaves through the network interface, which this
# workplace forbids. LOCALHOST keeps all traffic on shared memory / loopback.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# A private domain per run keeps concurrent runs (two developers' tests, CI) from seeing each other's nodes.
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(($$ % 100 + 1))}"
