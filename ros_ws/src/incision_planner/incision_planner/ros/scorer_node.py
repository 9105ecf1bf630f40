"""Scorer: aggregates the workers' metric sets into F per candidate, ranks, publishes scores and markers.

The weights (eqs 22, 23; one per weighted row of the metric table) are ROS parameters with the paper's defaults;
changing one re-scores every plan it holds from the stored sets (a plan whose request overrode them keeps its
own). A result that arrives before its plan's scene is held, a few plans' worth at most. A result counts only if
it is well-formed, for the plan's candidate point, from the worker the planner handed that job to, and of a live
planner session's plan scene: a plan bag played into the graph changes no ranking. Each result is ranked as it
comes (:mod:`..planning.scoreboard`); interim scores carry the candidates scored since the plan's previous
scores, a complete (or re-scored) plan's every candidate.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from incision_msgs_py.msg import CandidateScore, PlannerSession, PlanScene, PlanScores, RolloutJob, RolloutResult
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from visualization_msgs.msg import Marker, MarkerArray

from ..core.metrics import CostWeights, Weighting, metric_table, weight_defaults
from ..core.model import CandidateRecord
from ..planning.diagnostics import scorer_status
from ..planning.handouts import Handouts
from ..planning.parameters import ParamInfo, param
from ..planning.scoreboard import ScoreBoard
from . import topics
from .diagnostics import publish_diagnostics
from .messages import (
    point_array,
    record_from_result_msg,
    record_to_score,
    result_problem,
    weights_from_msg,
    weights_to_msg,
)
from .params import ParameterError, config_with, declare_described, declare_parameters
from .runtime import spin_node

_MAX_ORPHANS_PER_PLAN = 1024
#: s; a result for a candidate whose job the scorer never heard of (it missed it: started after the job went
#: out) is used when it is still unheard of this long after the result first came (the planner's re-send).
_JOB_WAIT_S = 1.0


@dataclass(frozen=True)
class ScorerConfig:
    """keep_plans : plans held.  orphan_plans : plans whose results are held while their plan scene has not
    arrived. The weights are parameters too, one per weight of the metric table (see :func:`declare_weights`)."""

    keep_plans: int = param(32, "plans held (their results and rankings), the oldest dropped first", low=1)
    orphan_plans: int = param(4, "plans whose results are held while their plan scene has not arrived", low=0,
                              runtime=True)

    def __post_init__(self) -> None:
        if self.keep_plans < 1:
            raise ValueError(f"keep_plans: must be >= 1, got {self.keep_plans}")
        if self.orphan_plans < 0:
            raise ValueError(f"orphan_plans: must be >= 0, got {self.orphan_plans}")


def declare_weights(node: Node) -> CostWeights:
    """One float parameter per weight of the metric table (default: the table's); the weights they give."""
    values = {name: declare_described(node, name, default, weight_info(name)) for name, default in
              weight_defaults().items()}
    try:
        return CostWeights(**{name: float(value) for name, value in values.items()})
    except (TypeError, ValueError) as error:
        raise ParameterError(f"{node.get_name()} parameters: {error}") from error


def weight_info(name: str) -> ParamInfo:
    """A weight's meaning, from its row of the metric table: F_f divides by its weights (their unit: the set's
    squared), F_delta scales by its own (the set's unit)."""
    metric = next(m for m in metric_table() if m.weight == name)
    divides = metric.weighting is Weighting.DIVIDE
    squared = f"({metric.unit})^2" if " " in metric.unit else f"{metric.unit}^2"
    return ParamInfo(f"weight of {metric.set_name} ({metric.label}) in {metric.term_label}: "
                     f"{'divides' if divides else 'scales'} it; a set re-scores every plan held",
                     squared if divides else metric.unit, low=0.0, runtime=True)


@dataclass
class _PlanState:
    total: int
    steps: int
    frame_id: str
    weights: CostWeights | None  # the request's override, or None for the scorer's parameters
    points: list[np.ndarray] = field(default_factory=list)  # the candidates' points, by candidate id
    results: dict[int, RolloutResult] = field(default_factory=dict)
    board: ScoreBoard[CandidateScore] | None = None  # the results scored with the plan's weights
    published_at: float = -math.inf
    markers_at: float = -math.inf
    # results whose job was not heard of yet, by (candidate id, worker): the latest and when the first came
    unconfirmed: dict[tuple[int, str], tuple[RolloutResult, float]] = field(default_factory=dict)
    session_id: str = ""  # the planner session that started the plan


class ScorerNode(Node):
    def __init__(self, **kwargs: object) -> None:
        super().__init__("scorer", **kwargs)
        self.config: ScorerConfig = declare_parameters(self, ScorerConfig)
        self.weights = declare_weights(self)
        self._plans: OrderedDict[str, _PlanState] = OrderedDict()
        self._orphans: OrderedDict[str, list[RolloutResult]] = OrderedDict()  # results before their plan scene
        self._handouts = Handouts(self.config.keep_plans)  # who may answer which candidate
        self._sessions: set[str] = set()  # live planners' sessions heard of
        self._unheard: OrderedDict[str, PlanScene] = OrderedDict()  # plan scenes of sessions not heard of yet
        self._lock = threading.Lock()
        self.monotonic: Callable[[], float] = time.monotonic  # s; the bench's synthetic clock replaces it
        self._scores = self.create_publisher(PlanScores, topics.SCORES, topics.PLAN_SCENE_QOS)
        self._markers = self.create_publisher(MarkerArray, topics.MARKERS, topics.LATCHED)
        self.create_subscription(PlanScene, topics.PLAN_SCENE, self._on_plan_scene, topics.PLAN_SCENE_QOS)
        self.create_subscription(RolloutResult, topics.RESULTS, self._on_result, topics.RESULTS_QOS)
        self.create_subscription(RolloutJob, topics.JOBS, self._on_job, topics.STREAM)
        self.create_subscription(PlannerSession, topics.PLANNER_SESSION, self._on_planner_session, topics.LATCHED)
        publish_diagnostics(self, lambda: [scorer_status(self.get_fully_qualified_name(), len(self._plans),
                                                         self.config.keep_plans)])
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self.get_logger().info(f"scorer ready, weights {self.weights}")

    # ------------------------------------------------------------------ parameters
    def _split(self, parameters: list[Parameter]) -> tuple[ScorerConfig, CostWeights]:
        """The config and weights with these parameter values (validated)."""
        weights = {p.name: p.value for p in parameters if p.name in self.weights}
        others = {p.name: p.value for p in parameters if p.name in ScorerConfig.__dataclass_fields__}
        for name, value in weights.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"parameter {name}: expected a number, got {value!r}")
        return config_with(self.config, others), self.weights.replace(**{k: float(v) for k, v in weights.items()})

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        try:
            self._split(parameters)
        except (TypeError, ValueError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, parameters: list[Parameter]) -> None:
        self.config, self.weights = self._split(parameters)
        self.get_logger().info(f"weights now {self.weights}: re-scoring {len(self._plans)} plan(s)")
        with self._lock:
            plan_ids = list(self._plans)
        for plan_id in plan_ids:
            self._publish(plan_id, force=True)

    # ------------------------------------------------------------------ inputs
    def _on_planner_session(self, msg: PlannerSession) -> None:
        with self._lock:
            self._sessions.add(msg.session_id)
            held = [m for m in self._unheard.values() if m.session_id == msg.session_id]
            for m in held:
                del self._unheard[m.plan_id]
        for scene in held:  # they came before the session
            self._on_plan_scene(scene)

    def _on_plan_scene(self, msg: PlanScene) -> None:
        with self._lock:
            if msg.session_id not in self._sessions:  # a replayed bag's, or its planner not heard of yet
                self._unheard[msg.plan_id] = msg
                while len(self._unheard) > self.config.keep_plans:
                    self._unheard.popitem(last=False)
                return
        steps = 0
        try:
            steps = int(msg.settings.steps)
            override = weights_from_msg(msg.weights) if msg.override_weights else None
        except ValueError as error:
            self.get_logger().error(f"plan {msg.plan_id}: unusable plan scene: {error}")
            return
        points = [point_array(p) for p in msg.candidates]
        with self._lock:
            if msg.plan_id in self._plans:
                return
            self._plans[msg.plan_id] = _PlanState(msg.candidate_count, steps, msg.header.frame_id, override,
                                                  points, session_id=msg.session_id)
            while len(self._plans) > self.config.keep_plans:
                self._plans.popitem(last=False)
            early = self._orphans.pop(msg.plan_id, [])
        for result in early:
            self._on_result(result)

    def _on_result(self, msg: RolloutResult) -> None:
        with self._lock:
            plan = self._plans.get(msg.plan_id)
            if plan is None:
                held = self._orphans.setdefault(msg.plan_id, [])
                if len(held) < _MAX_ORPHANS_PER_PLAN:
                    held.append(msg)
                self._orphans.move_to_end(msg.plan_id)
                while len(self._orphans) > self.config.orphan_plans:
                    self._orphans.popitem(last=False)
                return
            if msg.candidate_id in plan.results or msg.candidate_id >= plan.total or msg.session_id != plan.session_id:
                return
            given = self._handouts.given(msg.plan_id, msg.candidate_id, msg.worker)
            if given is False:
                self.get_logger().warning(f"plan {msg.plan_id}: result of {msg.worker!r} for candidate "
                                          f"{msg.candidate_id}, whose job it was not given: ignored")
                return
            if given is None:
                key, now = (msg.candidate_id, msg.worker), self.monotonic()
                first = plan.unconfirmed.get(key, (msg, now))[1]
                if now - first < _JOB_WAIT_S:
                    plan.unconfirmed[key] = (msg, first)
                    return
            plan.unconfirmed.pop((msg.candidate_id, msg.worker), None)
            expected = plan.points[msg.candidate_id] if msg.candidate_id < len(plan.points) else None
            problem = result_problem(msg, plan.steps, expected)
            if problem:
                self.get_logger().warning(f"plan {msg.plan_id}: rejected result of {msg.worker}: {problem}")
                return
            plan.results[msg.candidate_id] = msg
            board = self._board(plan)
            if msg.candidate_id not in board:
                board.add(record_from_result_msg(msg, board.weights))
        self._publish(msg.plan_id)

    def _on_job(self, msg: RolloutJob) -> None:
        with self._lock:
            self._handouts.hand(msg.plan_id, msg.candidate_id, msg.worker)
            plan = self._plans.get(msg.plan_id)
            # Results of this candidate that came before its hand-out, from any worker: now they can be judged
            # (the one it was handed to is used, any other is ignored, and said so).
            held = [plan.unconfirmed.pop(key) for key in list(plan.unconfirmed) if key[0] == msg.candidate_id] \
                if plan is not None else []
        for result, _ in held:
            self._on_result(result)

    # ------------------------------------------------------------------ outputs
    def _board(self, plan: _PlanState) -> ScoreBoard[CandidateScore]:
        """The plan's results scored with its weights (under the lock): scored again when the weights changed."""
        weights = plan.weights or self.weights
        if plan.board is None or plan.board.weights != weights:
            plan.board = ScoreBoard(weights, record_to_score)
            for result in plan.results.values():
                plan.board.add(record_from_result_msg(result, weights))
        return plan.board

    def score(self, plan_id: str) -> tuple[list[CandidateRecord], int | None, CostWeights] | None:
        """A plan's records in candidate order, the optimum's position among them (None: none feasible) and the
        weights; None for a plan not held."""
        with self._lock:
            plan = self._plans.get(plan_id)
            if plan is None:
                return None
            board = self._board(plan)
            records, best = board.records(), board.optimum
        return records, _position(records, best), board.weights

    def _publish(self, plan_id: str, force: bool = False) -> None:
        """Scores and markers of a plan: every candidate when it completes (or ``force``); else at most every
        0.25 s the candidates scored since its previous scores (none new: nothing), and the markers at most every
        1 s to their readers only (progress for viewers; the costs: doc/design.md, Measurements)."""
        with self._lock:
            plan = self._plans.get(plan_id)
            if plan is None:
                return
            now = self.monotonic()
            final = force or len(plan.results) == plan.total
            if not (final or now - plan.published_at >= 0.25):
                return
            board = self._board(plan)
            rows = board.rows() if final else board.new_rows()
            if not (final or rows):
                return
            plan.published_at = now
            markers = final or (now - plan.markers_at >= 1.0 and self._markers.get_subscription_count() > 0)
            if markers:
                plan.markers_at = now
            records = board.records() if markers else []
            done, best, weights = len(board), board.optimum, board.weights
        msg = PlanScores(plan_id=plan_id, done=done, total=plan.total, complete=done == plan.total,
                         optimal_candidate_id=best)
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = plan.frame_id
        msg.weights = weights_to_msg(weights)
        msg.candidates = rows
        self._scores.publish(msg)
        if markers:
            self._markers.publish(candidate_markers(records, _position(records, best), plan.frame_id, plan_id))


def _position(records: list[CandidateRecord], candidate_id: int) -> int | None:
    """Where candidate ``candidate_id`` is in ``records`` (None: not there, e.g. -1)."""
    return next((i for i, r in enumerate(records) if r.candidate_id == candidate_id), None)


def candidate_markers(records: list[CandidateRecord], best: int | None, frame_id: str, plan_id: str) -> MarkerArray:
    """Spheres coloured by log F (green = low, yellow = high), excluded ones red, the optimum cyan and bigger,
    with a text label (F, or why the candidate is excluded) above each."""
    feasible = [r.cost.f for r in records if r.cost is not None and r.cost.f > 0]
    low = math.log10(min(feasible)) if feasible else 0.0
    high = math.log10(max(feasible)) if feasible else 1.0
    markers = MarkerArray()
    clear = Marker(action=Marker.DELETEALL)
    clear.header.frame_id = frame_id
    markers.markers.append(clear)
    for position, record in enumerate(records):
        marker = Marker(ns=f"candidates/{plan_id}", id=record.candidate_id, type=Marker.SPHERE, action=Marker.ADD)
        marker.header.frame_id = frame_id
        marker.pose.position.x, marker.pose.position.y, marker.pose.position.z = (float(v) for v in record.point)
        marker.pose.orientation.w = 1.0
        size = 0.008 if position == best else 0.005
        marker.scale.x = marker.scale.y = marker.scale.z = size
        marker.color.a = 1.0
        if record.cost is None:
            marker.color.r = 1.0
        elif position == best:
            marker.color.g, marker.color.b = 1.0, 1.0
        else:
            value = math.log10(max(record.cost.f, 1e-9))
            shade = 0.0 if high == low else float(np.clip((value - low) / (high - low), 0.0, 1.0))
            marker.color.r, marker.color.g = shade, 1.0
        markers.markers.append(marker)
        label = Marker(ns=f"labels/{plan_id}", id=record.candidate_id, type=Marker.TEXT_VIEW_FACING,
                       action=Marker.ADD)
        label.header.frame_id = frame_id
        label.pose.position.x, label.pose.position.y = marker.pose.position.x, marker.pose.position.y
        label.pose.position.z = marker.pose.position.z + 0.006
        label.scale.z = 0.003
        label.color.r = label.color.g = label.color.b = label.color.a = 1.0
        label.text = f"F={record.cost.f:.3g}" if record.cost is not None else record.outcome.label
        markers.markers.append(label)
    return markers


def main(args: list[str] | None = None) -> None:
    spin_node(args, ScorerNode)

if __name__ == "__main__":
    main()
