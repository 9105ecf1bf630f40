"""What a plan leaves behind, for the planner node: its scene (latched, with markers), its progress, its answer
(a PlanResult, which the service response copies), its bag and the report next to it.

:class:`PlanOutputs` owns the publishers of these and the recorder process (:mod:`.recording`), which writes the
bags and reports off the answer's path; it never blocks an executor thread (:func:`off_executor`).
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any, TypeVar

import numpy as np
from incision_msgs_py.msg import PlannerSession, PlanProgress, PlanResult, PlanScene, PlanScores, RecordingStatus
from incision_msgs_py.srv import RecordPlan
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.impl.rcutils_logger import RcutilsLogger
from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from ..bag.writer import UNBOUNDED, BagLimits
from ..core.chain import ToolChain
from ..core.model import Outcome, Scene
from ..core.placement import common_failure
from ..core.plan_document import plan_settings
from ..core.urdf import chain_urdf
from ..planning.cloud_sharing import CloudSharing
from ..planning.goals import Cancellation, eta_s
from ..planning.intake import PlanCall
from ..planning.session import Received
from ..planning.study_driver import StudyAnswer
from . import topics
from .messages import make_plan_scene, point_msg, set_typed_studies, settings_to_msg, weights_to_msg
from .recording.process import RecorderProcess, recorder_service
from .scene_inputs import HeldInput, serialized_input
from .visualization import scene_markers

ResponseT = TypeVar("ResponseT")


class PlanOutputs:
    """The planner's outputs: plan scenes and their markers, progress, results, the robot description (latched,
    at once), and each recorded plan's bag and report, which its recorder (a child process) writes.

    Parameters
    ----------
    node : the planner node (publishers, clock, logger, context).   chain : the robot + tool of every plan.
    write_report : write a report next to each recorded plan's bag.
    session : the planner's session, published latched with the plans in flight (again at each plan's start and
        end); every plan scene carries it.
    on_recording_error : ``(plan_id, message)`` when a plan's bag fails (its recording stops, the plan goes on).
    bag_limits : every bag's disk bounds.
    """

    def __init__(self, node: Node, chain: ToolChain, write_report: bool,
                 on_recording_error: Callable[[str, str], None], session: PlannerSession,
                 bag_limits: BagLimits = UNBOUNDED) -> None:
        self._node, self._session = node, session
        self._session_pub = node.create_publisher(PlannerSession, topics.PLANNER_SESSION, topics.LATCHED)
        self._session_lock = threading.Lock()
        self._session_pub.publish(session)
        self._log = node.get_logger()
        self._plan_scene = node.create_publisher(PlanScene, topics.PLAN_SCENE, topics.PLAN_SCENE_QOS)
        self._cloud_sharing = CloudSharing(topics.PLAN_SCENE_QOS.depth)  # an unchanged cloud is sent once
        self._plan_scene_lock = threading.Lock()  # one order of plan scenes for the sharing and the wire
        self._scene_markers = node.create_publisher(MarkerArray, topics.SCENE_MARKERS, topics.LATCHED)
        self._progress = node.create_publisher(PlanProgress, topics.PROGRESS, topics.STREAM)
        self._result = node.create_publisher(PlanResult, topics.PLAN_RESULT, topics.LATCHED)
        self._description = node.create_publisher(String, topics.ROBOT_DESCRIPTION, topics.LATCHED)
        self._description.publish(String(data=chain_urdf(chain)))
        group = ReentrantCallbackGroup()
        self._record = node.create_client(RecordPlan, recorder_service(node.get_name()), callback_group=group)
        self._recorded: set[str] = set()  # plans whose bag is open, until their result is published
        self._open_bags: dict[str, str] = {}  # plan id -> bag path, until the recorder says the bag is closed
        self._closed = False  # the node is going away (close): nothing more is published
        # A recorder that dies is noticed at once: its bags are said torn (the planner speaks for it)
        self._recording_pub = node.create_publisher(RecordingStatus, topics.RECORDING, topics.PLAN_SCENE_QOS)
        # In the planner's namespace, with its remapping rules (its command line: the planner's process is its own)
        self.recorder = RecorderProcess(node.get_name(), write_report, bag_limits, node.get_namespace(), sys.argv,
                                        on_exit=self._recorder_exited)

        def on_status(msg: RecordingStatus) -> None:
            if msg.bag_closed:
                self._open_bags.pop(msg.plan_id, None)
            if msg.message:
                on_recording_error(msg.plan_id, msg.message)

        node.create_subscription(RecordingStatus, topics.RECORDING, on_status, topics.PLAN_SCENE_QOS,
                                 callback_group=group)

    async def start(self, call: PlanCall, cancellation: Cancellation | None = None) -> tuple[str, list[str]]:
        """Have the recorder open the plan's bag if it is recorded (with the scene inputs the plan planned with),
        then publish its scene and markers. Returns the bag's path ("" when not recorded) and the call's notes,
        with why the plan is not recorded if its bag failed. A ``cancellation`` ends the wait for the recorder."""
        notes, bag_path = list(call.notes), ""
        if call.bag is not None:
            abort = threading.Event()
            if cancellation is not None:
                cancellation.bind(lambda _why: abort.set() or False)  # the plan's own stage stops it next
            scene = [serialized_input(h) for h in call.scene_inputs if isinstance(h, HeldInput)]
            error = await self._ask_recorder(RecordPlan.Request(plan_id=call.plan_id, bag_path=str(call.bag),
                                                                scene=scene), abort)
            if error:
                notes.append(f"not recorded: {error}")
                self._log.error(f"plan {call.plan_id}: not recorded: {error}")
            else:
                bag_path = str(call.bag)
                self._recorded.add(call.plan_id)
                self._open_bags[call.plan_id] = bag_path
        self._in_flight(call.plan_id, True)  # before its jobs: workers run only the jobs of plans in flight
        s = call.scene
        with self._plan_scene_lock:
            carrier = self._cloud_sharing.source_for(call.plan_id, s.forbidden)
            scene_msg = plan_scene_msg(call, self._node.get_clock().now().to_msg(), forbidden_from=carrier)
            scene_msg.session_id, scene_msg.session_started = self._session.session_id, self._session.header.stamp
            scene_msg.recorded = bool(bag_path)
            self._plan_scene.publish(scene_msg)
        self._scene_markers.publish(scene_markers(s.frame_id, s.forbidden, s.tumour_center, s.tumour_radius,
                                                  s.path_poses))
        return bag_path, notes

    async def _ask_recorder(self, request: RecordPlan.Request, abort: threading.Event | None = None,
                            timeout_s: float = 120.0) -> str:
        """Call the recorder's service (it may still be starting): "" or why it failed."""
        return str(await off_executor(lambda: self._request_recorder(request, abort or threading.Event(),
                                                                     timeout_s)))

    #: s; a request the recorder has not answered in this long is sent again (a recorder that was restarted may
    #: not have had its service matched yet; opening the same plan's bag twice is answered as once)
    RESEND_S = 5.0

    def _request_recorder(self, request: RecordPlan.Request, abort: threading.Event, timeout_s: float) -> str:
        """:meth:`_ask_recorder` in a thread of its own: waits for the service while the recorder's process is
        up (a recorder that died is known at once: its exit), and at most ``timeout_s``."""
        name = self.recorder.node_name
        self.recorder.ensure_running()
        deadline = time.monotonic() + timeout_s
        pending: Future | None = None
        sent = 0.0
        while time.monotonic() < deadline:
            if abort.is_set():
                return "the call was cancelled while the recorder started"
            if not self.recorder.running() and not self.recorder.wait_running(1.0):
                return self.recorder.last_exit or f"the recorder ({name}) is not running"
            if pending is not None and pending.done():
                response = pending.result()
                return "" if response is not None and response.success else str(getattr(response, "message", ""))
            if self._record.service_is_ready() and (pending is None or time.monotonic() - sent > self.RESEND_S):
                if pending is not None:
                    self._record.remove_pending_request(pending)
                pending, sent = self._record.call_async(request), time.monotonic()
            time.sleep(0.02)
        return f"the recorder ({name}) did not answer within {timeout_s:g} s"

    def _recorder_exited(self, reason: str, restart: bool) -> None:
        """The recorder's process ended unasked (its watching thread): every bag it held open is torn. Says so
        for each on :data:`topics.RECORDING` (the plans in flight then note it in their answers)."""
        self._log.error(f"{reason}; {'restarting it' if restart else 'it is started again when next needed'}")
        for plan_id, bag_path in list(self._open_bags.items()):
            self._open_bags.pop(plan_id, None)
            status = RecordingStatus(plan_id=plan_id, bag_path=bag_path, bag_closed=True, bag_complete=False,
                                     report_closed=True, message=(
                                         f"recording stopped: {reason}; its bag {bag_path} is torn: repair it "
                                         f"with `python -m incision_planner.bag.recover {bag_path}`"))
            status.header.stamp = self._node.get_clock().now().to_msg()
            if not self._closed and self._node.context.ok():
                self._recording_pub.publish(status)

    def ended(self, plan_id: str) -> None:
        """The plan is over (answered): its jobs, if played again from a bag, are nobody's."""
        self._in_flight(plan_id, False)

    def _in_flight(self, plan_id: str, running: bool) -> None:
        with self._session_lock:
            plans = [p for p in self._session.plans if p != plan_id] + ([plan_id] if running else [])
            self._session.plans = plans
            if not self._closed:
                self._session_pub.publish(self._session)

    def close(self) -> None:
        """The node is going away: stop the recorder's process (it closes its bags) and publish nothing more.
        The plans still in flight end when their calls' coroutines are dropped, after the node is destroyed:
        their ``ended`` must not publish on a destroyed publisher (an InvalidHandle traceback)."""
        self._closed = True
        self.recorder.close_all()

    def progress(self, plan_id: str, received: Received, workers: int) -> PlanProgress:
        """Publish a plan's progress after an accepted result; returns the message."""
        msg = PlanProgress(plan_id=plan_id, done=received.done, total=received.total, workers=workers,
                           elapsed_s=received.elapsed_s)
        # the jobs left at the pace so far (candidates and study jobs alike are one rollout each)
        msg.eta_s = eta_s(received.done, received.total, received.elapsed_s)
        msg.header.stamp = self._node.get_clock().now().to_msg()
        self._progress.publish(msg)
        return msg

    def answer(self, call: PlanCall, scores: PlanScores | None, error: str, notes: Sequence[str], elapsed_s: float,
               studies: StudyAnswer | None, bag_path: str) -> PlanResult:
        """The plan's answer (:func:`plan_result`, stamped now) with its studies' and its bag's path."""
        result = plan_result(call, scores, error, notes, elapsed_s, self._node.get_clock().now().to_msg(), self._log)
        if studies is not None:
            set_studies(result, studies, call.scene)
        result.bag_path = bag_path
        return result

    def finish(self, result: PlanResult) -> None:
        """Publish the plan's result. A recorded plan's recorder closes its bag once it has written the plan's
        traffic up to this result, then writes its report, and says so on :data:`topics.RECORDING`."""
        self._recorded.discard(result.plan_id)
        self._result.publish(result)

    async def abandon(self, plan_id: str) -> None:
        """Close the bag of a plan that ended in an internal error, if it has one."""
        if plan_id in self._recorded:
            self._recorded.discard(plan_id)
            if plan_id in self._open_bags:  # (a bag of a recorder that died is closed already, torn)
                await self._ask_recorder(RecordPlan.Request(plan_id=plan_id, close=True), timeout_s=5.0)


def plan_scene_msg(call: PlanCall, stamp: Any, forbidden_from: str = "") -> PlanScene:
    """The plan's latched scene for the workers and the scorer, with its candidates; without its forbidden cloud
    when ``forbidden_from`` names the earlier plan scene that carries it (planning/cloud_sharing.py)."""
    s = call.scene
    msg = make_plan_scene(call.plan_id, s.frame_id, s.forbidden[:0] if forbidden_from else s.forbidden,
                          s.tumour_center, s.tumour_radius, s.path_poses, s.duration, s.settings, s.weights,
                          call.override_weights, len(s.candidates), stamp,
                          regions=None if forbidden_from else s.forbidden_regions, region_names=s.region_names)
    msg.forbidden_from = forbidden_from
    msg.candidates = [point_msg(p) for p in s.candidates.points]
    msg.body_vertices = np.asarray(s.body_vertices, dtype=float).ravel().tolist()
    msg.body_faces = np.asarray(s.body_faces, dtype=np.int64).ravel().tolist()
    return msg


def plan_result(call: PlanCall, scores: PlanScores | None, error: str, notes: Sequence[str], elapsed_s: float,
                stamp: Any, logger: RcutilsLogger) -> PlanResult:
    """The plan's answer: from the scorer's complete ranking ``scores``, or (None) failed with ``error``; the
    ``notes`` join its message."""
    s = call.scene
    result = PlanResult(plan_id=call.plan_id, planning_time_s=elapsed_s, dropped_points=call.dropped_points,
                        robust_candidate_id=-1, robust_p_feasible=math.nan, nominal_p_feasible=math.nan,
                        best_base_index=-1, best_base_candidate_id=-1, convergence_holds=-1,
                        convergence_max_relative_f_change=math.nan)
    result.settings_json = json.dumps(plan_settings(s))
    result.settings, result.weights = settings_to_msg(s.settings), weights_to_msg(s.weights)
    result.header.stamp = stamp
    result.header.frame_id = s.frame_id
    if scores is not None:
        _fill_result(result, scores, s.frame_id, logger)
    else:
        result.success = False
        result.message = error
    if notes:
        result.message = "; ".join([result.message, *notes]) if result.message else "; ".join(notes)
    return result


def set_studies(result: PlanResult, answer: StudyAnswer, scene: Scene) -> None:
    """The studies' answer into the plan's result: ``studies_json`` (the plan.json sections), their typed
    summaries, and the uncertainty study's robust and nominal optimum (-1 / NaN when there is none)."""
    result.studies_json = json.dumps(answer.studies)
    set_typed_studies(result, answer.studies)
    study = answer.uncertainty
    robust = study.of(study.robust_id) if study is not None else None
    nominal = study.of(study.nominal_id) if study is not None else None
    if study is not None and study.robust_id is not None:
        k = study.robust_id
        result.robust_candidate_id = k
        result.robust_index = [int(v) for v in scene.candidates.indices[k]]
        result.robust_point = point_msg(scene.candidates.points[k])
    result.robust_p_feasible = robust.p_feasible if robust is not None else math.nan
    result.nominal_p_feasible = nominal.p_feasible if nominal is not None else math.nan


def _fill_result(result: PlanResult, scores: PlanScores, frame_id: str, logger: RcutilsLogger) -> None:
    result.candidates = list(scores.candidates)
    best = scores.optimal_candidate_id
    if best < 0:
        result.success = False
        counts: dict[str, int] = {}
        for s in scores.candidates:
            counts[Outcome(s.reason).label] = counts.get(Outcome(s.reason).label, 0) + 1
        result.message = f"no feasible candidate (excluded: {counts})"
        alike = common_failure([{"reason": Outcome(s.reason).label, "feasible": s.feasible,
                                 "forbidden_region": getattr(s, "forbidden_region", "")} for s in scores.candidates])
        result.message += f"; {alike}" if alike else ""
        result.optimal_candidate_id = 0
        result.f = result.f_f = result.f_delta = result.f_kappa = math.nan
        return
    score = next(s for s in scores.candidates if s.candidate_id == best)
    result.success = True
    result.optimal.header.frame_id = frame_id
    result.optimal.header.stamp = result.header.stamp
    result.optimal.point = score.point
    result.optimal_index = list(score.index)
    result.optimal_candidate_id = best
    result.f, result.f_f, result.f_delta, result.f_kappa = score.f, score.f_f, score.f_delta, score.f_kappa
    result.term_names, result.term_values = list(score.term_names), list(score.term_values)
    logger.info(
        f"plan {result.plan_id}: optimal candidate {best} {[int(v) for v in score.index]} at "
        f"[{score.point.x:.4f}, {score.point.y:.4f}, {score.point.z:.4f}] F = {score.f:.6g} "
        f"in {result.planning_time_s:.2f} s"
    )


def copy_result(result: PlanResult, response: ResponseT) -> ResponseT:
    """The service response from the plan's result: every response field is the result's field of that name
    (PlanResult has the response's fields and a header)."""
    return copy_fields(result, response)


def copy_fields(source: Any, target: ResponseT, names: Iterable[str] | None = None) -> ResponseT:
    """``target`` with its fields (or ``names``) set to ``source``'s fields of the same names (messages, or a
    service's request / response and an action's goal / result / feedback)."""
    for name in target.get_fields_and_field_types() if names is None else names:  # type: ignore[attr-defined]
        setattr(target, name, getattr(source, name))
    return target


def off_executor(function: Callable[[], Any]) -> Future:
    """Run blocking work (closing a bag, writing a report) off the executor: a future to await."""
    future = Future()

    def run() -> None:
        try:
            future.set_result(function())
        except Exception as error:  # delivered to the awaiting plan
            future.set_exception(error)

    threading.Thread(target=run, name="plan-finish", daemon=True).start()
    return future
