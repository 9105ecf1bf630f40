#!/usr/bin/env bash
# SROS2 keystore of the graph: a CA, one enclave per process kind (planner, simulator, scorer, recorder,
# client, viewer) and their permissions, generated from the topic table (incision_planner.ros.security), so
# each enclave may use exactly the topics and services of its nodes; a graph in NAMESPACE has its enclaves
# (/or2/incision_planner/planner, ...) and names under it. Needs a full ROS 2 Jazzy install (sros2;
# the PyPI wheels have no ros2 CLI and no DDS-Security plugins). README "Security".
#   usage: scripts/sros2_keystore.sh [KEYSTORE] [WORKERS] [NAMESPACE]  (default out/sros2/keystore, 2 workers, /)
# Then: ros2 launch incision_planner planner.launch.py secure:=true keystore:=KEYSTORE workers:=WORKERS
#       [namespace:=NAMESPACE]   (one keystore may hold the enclaves of several namespaces: run it once for each)
# sros2 writes ROS_DOMAIN_ID (default 0) into the governance and the permissions: create the keystore with the
# domain the graph runs on. Keep KEYSTORE/private off shared disks: it holds the CA's private key.
set -euo pipefail
keystore="${1:-out/sros2/keystore}"
workers="${2:-2}"
namespace="${3:-/}"
policy="$(dirname "$keystore")/policy${namespace//\//_}.xml"
policy="${policy/%policy_.xml/policy.xml}"
python="${PYTHON:-python3}"
command -v ros2 >/dev/null || { echo "sros2_keystore: no ros2 CLI (source /opt/ros/jazzy/setup.bash)" >&2; exit 1; }

mapfile -t enclaves < <("$python" -m incision_planner.ros.security --workers "$workers" --output "$policy" \
                        --namespace "$namespace" --list-enclaves)
[[ -d "$keystore" ]] || ros2 security create_keystore "$keystore"
for enclave in "${enclaves[@]}"; do
    ros2 security create_enclave "$keystore" "$enclave"
    # Replaces the enclave's allow-all default permissions with the policy's, signed by the keystore's CA.
    ros2 security create_permission "$keystore" "$enclave" "$policy"
done
echo "sros2_keystore: $keystore: ${#enclaves[@]} enclaves in namespace $namespace (${enclaves[*]}) for ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-0}," \
     "policy $policy"
