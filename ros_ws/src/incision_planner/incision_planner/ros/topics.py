"""Topic and service names and their QoS: one place, so every node, the recorder and the replay agree."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# Scene inputs, published by the planning station (latched).
SCENE_FORBIDDEN = "/scene/forbidden"  # sensor_msgs/PointCloud2
SCENE_TUMOUR = "/scene/tumour"  # sensor_msgs/PointCloud2
SCENE_PATH = "/scene/path"  # geometry_msgs/PoseArray
SCENE_CANDIDATES = "/scene/candidates"  # geometry_msgs/PoseArray (positions used), optional

# The graph's own topics.
PLAN_SCENE = "/incision_planner/plan_scene"  # incision_msgs_py/PlanScene (latched)
JOBS = "/incision_planner/jobs"  # incision_msgs_py/RolloutJob
RESULTS = "/incision_planner/rollout_results"  # incision_msgs_py/RolloutResult
ROLLOUT_JOINT_STATES = "/incision_planner/rollout_joint_states"  # sensor_msgs/JointState, decimated
WORKER_STATUS = "/incision_planner/worker_status"  # incision_msgs_py/WorkerStatus
SCORES = "/incision_planner/scores"  # incision_msgs_py/PlanScores (latched)
MARKERS = "/incision_planner/markers"  # visualization_msgs/MarkerArray (latched)
PROGRESS = "/incision_planner/progress"  # incision_msgs_py/PlanProgress
PLAN_RESULT = "/incision_planner/plan_result"  # incision_msgs_py/PlanResult (latched)
ROBOT_DESCRIPTION = "/robot_description"  # std_msgs/String (latched): URDF of robot + tool
SCENE_MARKERS = "/incision_planner/scene_markers"  # visualization_msgs/MarkerArray (latched)
TRACE_MARKERS = "/incision_planner/trace_markers"  # visualization_msgs/MarkerArray (latched): optimum's trace
OPTIMAL_JOINT_STATES = "/incision_planner/optimal_joint_states"  # sensor_msgs/JointState: optimum's rollout

SERVICE = "/incision_planner/plan_incision"  # incision_msgs_py/srv/PlanIncision

SCENE_TOPICS = (SCENE_FORBIDDEN, SCENE_TUMOUR, SCENE_PATH, SCENE_CANDIDATES)

# Latched: a late subscriber still gets the last message(s) (transient local + reliable).
LATCHED = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
# Plan scenes: keep a few, so a worker that joins during concurrent plans gets each of them.
PLAN_SCENE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=16, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
# Work items and results: reliable, deep enough for a dense grid's burst of jobs.
STREAM = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10000, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
# Worker outputs keep a history for late-matching readers (the recorder and the planner may match a worker's
# publishers a moment after its first messages): transient local, so nothing published is lost to them.
# The history depth also bounds how far a busy reader (the scorer) may fall behind a worker before a result is
# overwritten unacknowledged: 256 results (~50 MB of 5000-step metric sets) is several seconds of a fast worker.
RESULTS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=256, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
# Depth: a 60-candidate plan is ~30k states; the recorder may trail the workers by most of them (it writes about
# 5k/s), and a state overwritten before it is acknowledged is lost to it.
JOINT_STATES_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=50000, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
HEARTBEAT = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
