"""The topic table: every topic's name, type and QoS in one place, read by the planner (its scene inputs), the
recorder (what a plan's bag holds) and the nodes, so they all agree. A new topic is one row of :data:`TOPICS`.

Every name is relative: it resolves in the node's namespace (``--ros-args -r __ns:=/or2``, a launch file's
namespace), so a namespaced graph is entirely under its namespace and in the root namespace the names are
``/scene/forbidden``, ``/incision_planner/...``. A name that starts with ``/`` stays absolute (``/tf``,
``/tf_static``, ``/diagnostics``: the ecosystem's convention).
"""

from __future__ import annotations

from typing import NamedTuple

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from incision_msgs_py.action import PlanIncision as PlanIncisionAction
from incision_msgs_py.msg import (
    PlannerSession,
    PlanProgress,
    PlanResult,
    PlanScene,
    PlanScores,
    RecordingStatus,
    RegionNames,
    RolloutJob,
    RolloutResult,
    RolloutTrajectory,
    SceneStatus,
    WorkerStatus,
)
from incision_msgs_py.srv import PlanIncision, RecordPlan
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_services_default
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from ..planning.bounds import PLAN_SCENES

# Scene inputs, published by the planning station (latched).
SCENE_FORBIDDEN = "scene/forbidden"  # sensor_msgs/PointCloud2
SCENE_TUMOUR = "scene/tumour"  # sensor_msgs/PointCloud2
SCENE_PATH = "scene/path"  # geometry_msgs/PoseArray
SCENE_CANDIDATES = "scene/candidates"  # geometry_msgs/PoseArray (positions used), optional
SCENE_FORBIDDEN_REGIONS = "scene/forbidden_regions"  # incision_msgs_py/RegionNames: names of the cloud's regions

# The graph's own topics.
PLAN_SCENE = "incision_planner/plan_scene"  # incision_msgs_py/PlanScene (latched)
JOBS = "incision_planner/jobs"  # incision_msgs_py/RolloutJob
RESULTS = "incision_planner/rollout_results"  # incision_msgs_py/RolloutResult
ROLLOUT_JOINT_STATES = "incision_planner/rollout_joint_states"  # sensor_msgs/JointState, decimated
WORKER_STATUS = "incision_planner/worker_status"  # incision_msgs_py/WorkerStatus
SCORES = "incision_planner/scores"  # incision_msgs_py/PlanScores (latched)
MARKERS = "incision_planner/markers"  # visualization_msgs/MarkerArray (latched)
PROGRESS = "incision_planner/progress"  # incision_msgs_py/PlanProgress
PLAN_RESULT = "incision_planner/plan_result"  # incision_msgs_py/PlanResult (latched)
ROBOT_DESCRIPTION = "robot_description"  # std_msgs/String (latched): URDF of robot + tool
SCENE_MARKERS = "incision_planner/scene_markers"  # visualization_msgs/MarkerArray (latched)
TRACE_MARKERS = "incision_planner/trace_markers"  # visualization_msgs/MarkerArray (latched): optimum's trace
OPTIMAL_JOINT_STATES = "incision_planner/optimal_joint_states"  # sensor_msgs/JointState: optimum's rollout
# A recorded plan's rollouts, one message each (worker -> recorder), which the recorder expands into the bag's
# two JointState streams and its /tf.
ROLLOUT_TRAJECTORIES = "incision_planner/rollout_trajectories"  # incision_msgs_py/RolloutTrajectory

# The robot's transforms in a plan's bag (ROS's own topics, absolute): written by the recorder from the
# trajectories (the arm's links per row of the JointState streams; the fixed links once), played by
# `ros2 bag play` or the viewing launch file to RViz / Foxglove. tf2_msgs has no wheel here: the row names its
# type, and bag/schema.py carries its definition.
TF = "/tf"
TF_STATIC = "/tf_static"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"

# The nodes' health (diagnostic_msgs/DiagnosticArray, 1 Hz): ROS's own topic, absolute whatever the namespace.
DIAGNOSTICS = "/diagnostics"

# The live planner's session (latched). Never recorded (a control row of TOPICS), so no bag can replay a session.
PLANNER_SESSION = "incision_planner/planner_session"  # incision_msgs_py/PlannerSession (latched)

SERVICE = "incision_planner/plan_incision"  # incision_msgs_py/srv/PlanIncision
# The same call as an action (feedback, cancel), under the service's name: an action's own services and topics
# live under ``<name>/_action/``, so the two never meet on the graph.
ACTION = SERVICE  # incision_msgs_py/action/PlanIncision
# The recorder's own: when a plan's bag and report are closed (latched, PLAN_SCENE_QOS); not in a bag (a control
# row of TOPICS), which is closed by then. Its service (incision_msgs_py/srv/RecordPlan) is ``<recorder node>/record``
# (:func:`.recording.process.recorder_service`), in the planner's namespace.
RECORDING = "incision_planner/recording"  # incision_msgs_py/RecordingStatus
RECORD_SERVICE = "planner_recorder/record"  # incision_msgs_py/srv/RecordPlan of the default planner's recorder
# The scene the planner holds (latched, whenever a scene topic arrives): what a scene publisher waits for before it
# leaves, and plan_client --wait-scene before it calls (ros/scene_inputs.py). Never recorded (a control row).
SCENE_STATUS = "incision_planner/scene_status"  # incision_msgs_py/SceneStatus


def service_qos(depth: int) -> QoSProfile:
    """rclpy's service profile with a deeper queue: a service's requests, or a client's answers, that a burst of
    ``depth`` calls may leave waiting to be taken (rclpy's default keeps 10 and overwrites the rest)."""
    default = qos_profile_services_default
    return QoSProfile(history=default.history, depth=depth, reliability=default.reliability,
                      durability=default.durability)


def _reliable(depth: int, latched: bool) -> QoSProfile:
    """Reliable, keep-last ``depth``; transient local (a late subscriber still gets the kept messages) or volatile."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


# Latched: a late subscriber still gets the last message.
LATCHED = _reliable(1, latched=True)
# Plan scenes: keep a few, so a worker that joins during concurrent plans gets each of them.
PLAN_SCENE_QOS = _reliable(PLAN_SCENES, latched=True)
# Work items and results: reliable, deep enough for a dense grid's burst of jobs.
STREAM = _reliable(10000, latched=False)
# Worker outputs keep a history for late-matching readers (the recorder and the planner may match a worker's
# publishers a moment after its first messages): transient local, so nothing published is lost to them.
# The history depth also bounds how far a busy reader (the scorer) may fall behind a worker before a result is
# overwritten unacknowledged: 256 results (~50 MB of 5000-step metric sets) is several seconds of a fast worker.
RESULTS_QOS = _reliable(256, latched=True)
# Depth: a 60-candidate plan is ~30k states; the recorder may trail the workers by most of them (it writes about
# 5k/s), and a state overwritten before it is acknowledged is lost to it.
JOINT_STATES_QOS = _reliable(50000, latched=True)
HEARTBEAT = _reliable(10, latched=False)
# A rollout's trajectory: one message per rollout (~40 kB for 500 rows), latched history for the recorder, which
# may match a worker late; as deep as the results, which it follows.
TRAJECTORIES_QOS = RESULTS_QOS
# tf2's own profiles: /tf reliable, volatile, depth 100; /tf_static latched.
TF_QOS = _reliable(100, latched=False)

# The roles of the graph's processes: who publishes and who subscribes each row (the SROS2 permissions of
# ros/security.py are generated from these columns). The recorder subscribes to every recorded row besides.
PLANNER = "planner"
SIMULATOR = "simulator"
SCORER = "scorer"
CLIENT = "client"  # the planning station: publishes the scene, calls the service
VIEWER = "viewer"  # RViz / Foxglove: reads what the graph shows
RECORDER = "recorder"  # the planner's recorder process (or rosbag2's): reads every recorded row
ROLES = (PLANNER, SIMULATOR, SCORER, CLIENT, VIEWER, RECORDER)


class Topic(NamedTuple):
    """One row of the topic table.

    name : the topic.  type : its message class (or, for a type without a Python package here, its name
        ``pkg/msg/Type``: :func:`type_name`).  qos : the profile its publishers offer.
    scene_input : a scene topic the planning station publishes and the planner reads.
    stream : a high-rate stream (the recorder subscribes to it only while a plan is being recorded).
    publishers, subscribers : the roles (:data:`ROLES`) whose nodes publish / subscribe to it.
    view : what a viewer plays from a plan's bag (RViz, Foxglove): read by no node of the graph but as the
        plan's own output, so playing these into a live graph changes no plan (:data:`VIEW_TOPICS`).
    recorded : in a plan's bag (every row but the graph's control topics: the planner session, which no bag
        may replay, and the recorder's own status, published once the bag is closed; and the trajectories,
        which the bag holds expanded).
    expanded : in a plan's bag, written by the recorder from the workers' trajectories
        (:data:`ROLLOUT_TRAJECTORIES`) rather than as received: it does not subscribe to these.
    """

    name: str
    type: type | str
    qos: QoSProfile
    scene_input: bool = False
    stream: bool = False
    publishers: tuple[str, ...] = ()
    subscribers: tuple[str, ...] = ()
    view: bool = False
    recorded: bool = True
    expanded: bool = False


class Service(NamedTuple):
    """One service (or action: ``action``) of the graph: name, type, the roles that serve it and those that call
    it."""

    name: str
    type: type
    servers: tuple[str, ...]
    clients: tuple[str, ...]
    action: bool = False


# Every topic of the graph, in the order a plan's bag lists them.
TOPICS: tuple[Topic, ...] = (
    Topic(SCENE_FORBIDDEN, PointCloud2, LATCHED, scene_input=True, publishers=(CLIENT,), subscribers=(PLANNER,)),
    Topic(SCENE_TUMOUR, PointCloud2, LATCHED, scene_input=True, publishers=(CLIENT,), subscribers=(PLANNER,)),
    Topic(SCENE_PATH, PoseArray, LATCHED, scene_input=True, publishers=(CLIENT,), subscribers=(PLANNER,)),
    Topic(SCENE_CANDIDATES, PoseArray, LATCHED, scene_input=True, publishers=(CLIENT,), subscribers=(PLANNER,)),
    Topic(SCENE_FORBIDDEN_REGIONS, RegionNames, LATCHED, scene_input=True, publishers=(CLIENT,),
          subscribers=(PLANNER,)),
    Topic(PLAN_SCENE, PlanScene, PLAN_SCENE_QOS, publishers=(PLANNER,), subscribers=(SIMULATOR, SCORER)),
    # The scorer reads the hand-outs too: it uses a result only from the worker its job went to.
    Topic(JOBS, RolloutJob, STREAM, publishers=(PLANNER,), subscribers=(SIMULATOR, SCORER)),
    # The planner re-sends results the scorer is missing.
    Topic(RESULTS, RolloutResult, RESULTS_QOS, publishers=(SIMULATOR, PLANNER), subscribers=(PLANNER, SCORER)),
    Topic(ROLLOUT_JOINT_STATES, JointState, JOINT_STATES_QOS, stream=True, publishers=(SIMULATOR,),
          subscribers=(VIEWER,), view=True, expanded=True),
    Topic(WORKER_STATUS, WorkerStatus, HEARTBEAT, publishers=(SIMULATOR,), subscribers=(PLANNER,)),
    Topic(SCORES, PlanScores, PLAN_SCENE_QOS, publishers=(SCORER,), subscribers=(PLANNER, VIEWER)),
    Topic(MARKERS, MarkerArray, LATCHED, publishers=(SCORER,), subscribers=(VIEWER,), view=True),
    Topic(PROGRESS, PlanProgress, STREAM, publishers=(PLANNER,), subscribers=(VIEWER,)),
    Topic(PLAN_RESULT, PlanResult, LATCHED, publishers=(PLANNER,), subscribers=(VIEWER,)),
    Topic(ROBOT_DESCRIPTION, String, LATCHED, publishers=(PLANNER,), subscribers=(VIEWER,), view=True),
    Topic(SCENE_MARKERS, MarkerArray, LATCHED, publishers=(PLANNER,), subscribers=(VIEWER,), view=True),
    Topic(TRACE_MARKERS, MarkerArray, LATCHED, publishers=(SIMULATOR,), subscribers=(VIEWER,), view=True),
    Topic(OPTIMAL_JOINT_STATES, JointState, JOINT_STATES_QOS, stream=True, publishers=(SIMULATOR,),
          subscribers=(VIEWER,), view=True, expanded=True),
    # Played from a plan's bag (the planning station's player) to the viewers; on the live graph nobody publishes
    # them (no second publisher of a played bag's /tf).
    Topic(TF, TF_MESSAGE, TF_QOS, publishers=(CLIENT,), subscribers=(VIEWER,), view=True, expanded=True),
    Topic(TF_STATIC, TF_MESSAGE, LATCHED, publishers=(CLIENT,), subscribers=(VIEWER,), view=True, expanded=True),
    Topic(ROLLOUT_TRAJECTORIES, RolloutTrajectory, TRAJECTORIES_QOS, stream=True, publishers=(SIMULATOR,),
          subscribers=(RECORDER,), recorded=False),
    # Control topics, never recorded.
    Topic(PLANNER_SESSION, PlannerSession, LATCHED, publishers=(PLANNER,), subscribers=(SIMULATOR, SCORER),
          recorded=False),
    # The planner speaks for a recorder that died: the bags it held are closed (torn) and say so.
    Topic(RECORDING, RecordingStatus, PLAN_SCENE_QOS, publishers=(RECORDER, PLANNER), subscribers=(PLANNER, CLIENT),
          recorded=False),
    Topic(SCENE_STATUS, SceneStatus, LATCHED, publishers=(PLANNER,), subscribers=(CLIENT, VIEWER), recorded=False),
    Topic(DIAGNOSTICS, DiagnosticArray, HEARTBEAT, publishers=(PLANNER, SIMULATOR, SCORER), subscribers=(VIEWER,),
          recorded=False),
)
# In this order (the planner unpacks them so): forbidden, tumour, path, candidates, forbidden_regions.
SCENE_INPUTS: tuple[Topic, ...] = tuple(t for t in TOPICS if t.scene_input)
# Rows no node of the live graph publishes or reads: a plan bag's transforms, played to viewers.
BAG_ONLY: frozenset[str] = frozenset({TF, TF_STATIC})

# In a plan's bag the scene inputs are kept under this prefix (``/incision_planner/input/scene/forbidden`` in the
# root namespace, ``/or2/incision_planner/input/scene/forbidden`` in ``/or2``): the bag still holds the scene
# exactly as the planner received it, but playing the bag into a live graph hands no planner an old scene.
# ``replay BAG --scene`` (or ``ros2 bag play --remap``) publishes them under their names.
RECORDED_INPUT_PREFIX = "incision_planner/input"
_SCENE_INPUT_NAMES = frozenset(t.name for t in SCENE_INPUTS)


def type_name(row: Topic) -> str:
    """``pkg/msg/Type`` of a row's type (its class, or the name it gives)."""
    if isinstance(row.type, str):
        return row.type
    module = row.type.__module__.split(".")
    return f"{module[0]}/{module[1]}/{row.type.__name__}"


def qualified(name: str, namespace: str = "/") -> str:
    """``name`` resolved in ``namespace`` (expansion only, no remapping): an absolute name stays as it is."""
    return name if name.startswith("/") else f"{namespace.rstrip('/')}/{name}"


def recorded_name(name: str) -> str:
    """The name (relative, as the rows') under which a plan's bag holds topic ``name`` of :data:`TOPICS`: a scene
    input under :data:`RECORDED_INPUT_PREFIX`, every other topic under its own name."""
    return f"{RECORDED_INPUT_PREFIX}/{name}" if name in _SCENE_INPUT_NAMES else name


def bag_topic(name: str, namespace: str = "/") -> str:
    """The topic name a plan's bag recorded in ``namespace`` gives topic ``name`` of :data:`TOPICS` (fully
    qualified, as on the graph: ``/incision_planner/jobs``, ``/or2/incision_planner/input/scene/path``)."""
    return qualified(recorded_name(name), namespace)


def relative_of(bag_name: str) -> str | None:
    """The relative name (:func:`recorded_name` of a row, or a scene input) that a bag's topic carries, whatever
    namespace the bag was recorded in (``/or2/incision_planner/jobs`` -> ``incision_planner/jobs``; an absolute row
    as it is: ``/tf``), or None for a topic not of this table. The longest name the bag's topic ends with wins
    (the recorded inputs)."""
    for name in _KNOWN_RELATIVE:
        if name.startswith("/"):  # an absolute row (/tf): the same name in every namespace
            if bag_name == name:
                return name
        elif bag_name == f"/{name}" or bag_name.endswith(f"/{name}"):
            return name
    return None


def scene_input_of(bag_name: str) -> str | None:
    """The scene input topic (relative) a bag's topic carries (a plan bag's recorded input, or a scene bag's own
    topic, recorded in any namespace), or None for any other topic."""
    name = (relative_of(bag_name) or "").removeprefix(f"{RECORDED_INPUT_PREFIX}/")
    return name if name in _SCENE_INPUT_NAMES else None


RECORDED: tuple[Topic, ...] = tuple(t for t in TOPICS if t.recorded)
#: The topics of the README's viewing recipe (``ros2 bag play <bag> --topics ...``), as a bag of the root namespace
#: names them.
VIEW_TOPICS: tuple[str, ...] = tuple(bag_topic(t.name) for t in TOPICS if t.view)
# Longest first: ``relative_of`` takes the first a bag's topic ends with.
_KNOWN_RELATIVE = sorted({recorded_name(t.name) for t in TOPICS} | _SCENE_INPUT_NAMES, key=len, reverse=True)

# Every service of the graph. The recorder's is ``<planner node>_recorder/record`` (the default planner's here).
SERVICES: tuple[Service, ...] = (
    Service(SERVICE, PlanIncision, servers=(PLANNER,), clients=(CLIENT,)),
    Service(RECORD_SERVICE, RecordPlan, servers=(RECORDER,), clients=(PLANNER,)),
    Service(ACTION, PlanIncisionAction, servers=(PLANNER,), clients=(CLIENT,), action=True),
)
