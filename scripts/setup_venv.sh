#!/usr/bin/env bash
# Create (if missing) and fill the venv from the pinned requirements, then make the ROS wheels usable for a
# rosidl build on this machine. Idempotent; `make setup` runs it only when the requirements change.
#   usage: scripts/setup_venv.sh [VENV]      (default: <repo>/.venv; PYTHON=python3.11 picks the interpreter)
#   REQUIREMENTS=requirements/runtime.txt installs what the nodes need to build and run (the Dockerfiles);
#   the default, requirements/dev.txt, adds the test and lint tools (`make setup`).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${1:-$root/.venv}"
python="${PYTHON:-python3.11}"
requirements="${REQUIREMENTS:-requirements/dev.txt}"
[[ "$requirements" = /* ]] || requirements="$root/$requirements"
export PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_INPUT=1

if [[ ! -x "$venv/bin/python" ]]; then
    echo "[setup] creating $venv with $("$python" --version 2>&1)"
    "$python" -m venv "$venv"
fi
# The ROS wheels are cp311 only; never replace an existing venv (it may be in use), just refuse it.
if ! "$venv/bin/python" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
    echo "[setup] $venv is not Python 3.11 (the ROS Jazzy wheels are cp311): remove it and re-run" >&2
    exit 1
fi

echo "[setup] installing ${requirements#"$root/"} (constrained by requirements/constraints.txt)"
# pip and setuptools first, at their pinned versions, so the resolver that installs the rest is the same.
"$venv/bin/python" -m pip install --quiet -c "$root/requirements/constraints.txt" pip setuptools
"$venv/bin/python" -m pip install --quiet -r "$requirements"

"$venv/bin/python" "$root/scripts/fix_wheel_cmake_paths.py" "$venv"
# The venv holds ~96 ROS package.xml files: keep colcon from ever crawling it as a workspace.
touch "$venv/COLCON_IGNORE"
