"""``plan_client``: call PlanIncision on a running graph, print the candidate table, write plan.json.

    plan_client [--json PATH] [--record] [--bag-dir DIR] [--grid X,Y,Z:STEP:I0-I1:J0-J1] [--weight w_x=5]
    plan_client [--json PATH] [--record] [--bag-dir DIR] [--grid X,Y,Z:STEP:I0-I1:J0-J1] [--weight w_x=5]
                [--wait-service S] [--wait-scene S] [--timeout S] [--wait-bag] [--action]
                [--uncertainty N --reg-rot-deg D --reg-trans-mm MM ... --weight-sensitivity --bases GRID]

``--action`` sends the call as a goal of the PlanIncision action instead: the plan's progress is printed as it
comes, and Ctrl-C (SIGINT) cancels the goal (the planner stops the plan and frees its workers) and prints what
was cancelled. ``--wait-scene S`` calls once the planner's scene status says it holds the required scene topics
(at most S s; else exit status 2 naming what is missing). The studies' flags are the offline plan's
(``incision_plan --help``). ``--ros-args -r __ns:=/or2`` calls the graph in ``/or2`` (the names resolve in the
client's namespace).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import rclpy
from action_msgs.msg import GoalStatus
from incision_msgs_py.action import PlanIncision as PlanIncisionAction
from incision_msgs_py.msg import RecordingStatus
from incision_msgs_py.srv import PlanIncision
from rclpy.action import ActionClient
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from rclpy.utilities import remove_ros_args

from ..core.metrics import CostWeights, parse_weight_overrides
from ..core.plan_document import STUDY_KEYS, with_studies
from ..core.studies.bases import base_grid
from ..ros import topics
from ..ros.messages import base_pose_to_msg, plan_json_from_scores, weights_to_msg
from ..ros.plan_outputs import copy_fields
from ..ros.scene_status import SceneStatusWatch
from .plan import (
    add_study_arguments,
    factor_range,
    format_summary,
    format_table,
    parse_grid,
    perturbation_model,
    print_studies,
    read_bases,
)


def build_request(args: argparse.Namespace) -> PlanIncision.Request:
    request = PlanIncision.Request(record=args.record, bag_dir=args.bag_dir or "")
    if args.grid:
        grid = parse_grid(args.grid)
        request.use_grid = True
        request.grid.origin.x, request.grid.origin.y, request.grid.origin.z = grid.origin
        request.grid.axis_1.x, request.grid.axis_1.y, request.grid.axis_1.z = grid.axis_1
        request.grid.axis_2.x, request.grid.axis_2.y, request.grid.axis_2.z = grid.axis_2
        request.grid.step = grid.step
        request.grid.i_min, request.grid.i_max = grid.i_range
        request.grid.j_min, request.grid.j_max = grid.j_range
    if args.weight:
        request.override_weights = True
        request.weights = weights_to_msg(parse_weight_overrides(args.weight, CostWeights()))
    set_study_request(request, args)
    return request


def set_study_request(request: PlanIncision.Request, args: argparse.Namespace) -> None:
    """The studies' fields of a request from the offline plan's flags (ValueError naming a bad flag): the flags'
    deg and mm become the request's rad and m, and a ``--bases`` grid its list of base poses."""
    if args.uncertainty:
        model = perturbation_model(args)
        request.uncertainty_draws = model.draws
        request.reg_rot_sigma_rad, request.reg_trans_sigma_m = model.rot_sigma_rad, model.trans_sigma_m
        request.reg_centre_given = model.centre is not None
        if model.centre is not None:
            request.reg_centre.x, request.reg_centre.y, request.reg_centre.z = model.centre
        request.forbidden_shift_sigma_m = model.forbidden_shift_sigma_m
        request.tumour_shift_sigma_m = model.tumour_shift_sigma_m
        request.study_seed = model.seed
        request.study_candidates = args.study_candidates
    if args.weight_sensitivity:
        request.weight_sensitivity = True
        request.weight_factor_low, request.weight_factor_high = factor_range(args.weight_sensitivity)
    if args.bases:
        request.bases = [base_pose_to_msg(b) for b in base_grid(read_bases(args.bases))]
    if args.check_convergence:
        request.check_convergence = args.check_convergence


def response_to_plan_json(response: PlanIncision.Response) -> dict[str, Any]:
    """The response in the offline plan's plan.json schema (plus the service's own fields)."""
    settings = json.loads(response.settings_json) if response.settings_json else {}
    optimal = response.optimal_candidate_id if response.success else None
    plan = plan_json_from_scores(
        response.candidates, optimal, settings, response.planning_time_s,
        extra={"plan_id": response.plan_id, "success": response.success, "message": response.message,
               "bag_path": response.bag_path, "dropped_points": response.dropped_points},
    )
    studies = json.loads(response.studies_json) if response.studies_json else {}
    return with_studies(plan, **studies) if studies else plan


def call(node: Node, request: PlanIncision.Request, wait_service_s: float, timeout_s: float
         ) -> tuple[PlanIncision.Response, float]:
    """The answer, and when the request was sent (``time.monotonic()``, s)."""
    client = node.create_client(PlanIncision, topics.SERVICE)
    name = node.resolve_service_name(topics.SERVICE)
    if not client.wait_for_service(timeout_sec=wait_service_s):
        raise TimeoutError(f"service {name} not available after {wait_service_s:g} s (is `planner` running?)")
    # The request topic matches first; a request sent before the reply path has matched can go unanswered.
    time.sleep(1.0)
    sent = time.monotonic()
    future = client.call_async(request)
    rclpy.spin_until_future_complete(node, future, timeout_sec=timeout_s)
    if not future.done():
        raise TimeoutError(f"no answer from {name} within {timeout_s:g} s")
    return future.result(), sent


def wait_for_scene(node: Node, timeout_s: float) -> None:
    """Until the planner's scene status says it holds the required scene topics. Raises TimeoutError naming what
    is missing."""
    watch = SceneStatusWatch(node)
    deadline = time.monotonic() + timeout_s
    while watch.lacks() and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
    lacking = watch.lacks()
    if lacking:
        raise TimeoutError(f"the planner holds no complete scene after {timeout_s:g} s: {'; '.join(lacking)}")


def spin_until(node: Node, future: Future, timeout_s: float, what: str) -> Any:
    """Spin until ``future`` is done (its result), in short turns so that Ctrl-C interrupts; TimeoutError."""
    deadline = time.monotonic() + timeout_s
    while not future.done() and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
    if not future.done():
        raise TimeoutError(f"{what} within {timeout_s:g} s")
    return future.result()


def print_feedback(feedback: PlanIncisionAction.Feedback) -> None:
    if feedback.waiting:
        print(f"waiting for a slot: place {feedback.waiting} in line", file=sys.stderr)
    else:
        eta = f", about {feedback.eta_s:.0f} s left" if feedback.eta_s >= 0 else ""
        print(f"plan {feedback.plan_id}: {feedback.done}/{feedback.total} candidates, {feedback.workers} worker(s), "
              f"{feedback.elapsed_s:.1f} s{eta}", file=sys.stderr)


def send_goal(node: Node, request: PlanIncision.Request, wait_server_s: float, timeout_s: float
              ) -> tuple[PlanIncisionAction.Result, int, float]:
    """The request as a goal of the PlanIncision action: its result, its final status (action_msgs/GoalStatus)
    and when it was sent (``time.monotonic()``, s). Ctrl-C cancels the goal and waits for its (cancelled) result."""
    client = ActionClient(node, PlanIncisionAction, topics.ACTION)
    name = node.resolve_service_name(topics.ACTION)
    if not client.wait_for_server(timeout_sec=wait_server_s):
        raise TimeoutError(f"action {name} not available after {wait_server_s:g} s (is `planner` running?)")
    time.sleep(1.0)  # as for the service: let the reply paths match before the goal is sent
    sent = time.monotonic()
    goal = spin_until(node, client.send_goal_async(copy_fields(request, PlanIncisionAction.Goal()),
                                                   feedback_callback=lambda msg: print_feedback(msg.feedback)),
                      wait_server_s, f"goal not accepted by {name}")
    if not goal.accepted:
        raise TimeoutError(f"goal rejected by {name}")
    result = goal.get_result_async()
    try:
        answer = spin_until(node, result, timeout_s, f"no result from {name}")
    except (KeyboardInterrupt, TimeoutError) as stop:
        print(f"plan_client: {'interrupted' if isinstance(stop, KeyboardInterrupt) else stop}: cancelling the goal",
              file=sys.stderr)
        spin_until(node, goal.cancel_goal_async(), wait_server_s, "the cancel not acknowledged")
        answer = spin_until(node, result, wait_server_s, "no result after the cancel")
    return answer.result, answer.status, sent


def wait_for_recording(node: Node, plan_id: str, timeout_s: float) -> dict[str, float]:
    """Until the recorder says the plan's bag and report are closed: when each closed (``time.monotonic()``,
    s; ``bag_complete`` 1.0 or 0.0). Raises TimeoutError."""
    closed: dict[str, float] = {}

    def on_status(msg: RecordingStatus) -> None:
        if msg.plan_id == plan_id:
            if msg.bag_closed:
                closed.setdefault("bag_closed", time.monotonic())
                closed["bag_complete"] = float(msg.bag_complete)
            if msg.report_closed:
                closed.setdefault("report_closed", time.monotonic())
            if msg.message:
                print(f"recorder: {msg.message}", file=sys.stderr)

    subscription = node.create_subscription(RecordingStatus, topics.RECORDING, on_status, topics.PLAN_SCENE_QOS)
    deadline = time.monotonic() + timeout_s
    while "report_closed" not in closed and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
    node.destroy_subscription(subscription)
    if "report_closed" not in closed:
        raise TimeoutError(f"plan {plan_id}: the bag and report not closed within {timeout_s:g} s")
    return closed


def main(args: list[str] | None = None) -> int:
    argv = remove_ros_args(args if args is not None else sys.argv)[1:]
    parser = argparse.ArgumentParser(prog="plan_client", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, help="write the plan (plan.json schema) to this file")
    parser.add_argument("--record", action="store_true", help="record the plan to an MCAP bag")
    parser.add_argument("--bag-dir", help="directory for the bag (default: the planner's bag_dir)")
    parser.add_argument("--grid", help="candidate grid X,Y,Z:STEP:I0-I1:J0-J1 (axes y, z); "
                        "write --grid=... when X is negative")
    parser.add_argument("--weight", action="append", default=[], help="weight override, e.g. w_x=5")
    parser.add_argument("--wait-service", type=float, default=30.0, help="seconds to wait for the service")
    parser.add_argument("--wait-scene", type=float, default=None, metavar="S",
                        help="call once the planner reports the required scene topics held (at most S s)")
    parser.add_argument("--timeout", type=float, default=1800.0, help="seconds to wait for the answer")
    parser.add_argument("--wait-bag", action="store_true",
                        help="after a recorded plan's answer, wait until its bag and report are closed")
    parser.add_argument("--action", action="store_true",
                        help="send the call as a PlanIncision action goal: progress as it comes, Ctrl-C cancels")
    add_study_arguments(parser)
    options = parser.parse_args(argv)
    try:
        request = build_request(options)
    except ValueError as error:
        print(f"plan_client: {error}", file=sys.stderr)
        return 2
    # With --action, Ctrl-C must leave the context up to send the cancel (rclpy's handler would shut it down).
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO if options.action else None)
    node = Node("plan_client")
    cancelled = False
    try:
        if options.wait_scene is not None:
            wait_for_scene(node, options.wait_scene)
        if options.action:
            response, status, sent = send_goal(node, request, options.wait_service, options.timeout)
            cancelled = status == GoalStatus.STATUS_CANCELED
            if cancelled:
                print(f"cancelled: plan {response.plan_id or '(not started)'}: {response.message}")
        else:
            response, sent = call(node, request, options.wait_service, options.timeout)
        call_s = time.monotonic() - sent
        plan = response_to_plan_json(response)
        if response.candidates:
            print(format_table(plan))
            print(format_summary(plan))
            print_studies({k: plan[k] for k in STUDY_KEYS if k in plan}, plan)
        print(f"success: {response.success}; {response.message or 'ok'}; planning {response.planning_time_s:.2f} s, "
              f"call {call_s:.2f} s")
        plan["call_s"] = call_s
        if response.bag_path:
            print(f"bag: {response.bag_path}")
            if options.wait_bag:
                closed = wait_for_recording(node, response.plan_id, options.timeout)
                plan["bag_closed_s"] = closed["bag_closed"] - sent
                plan["report_closed_s"] = closed["report_closed"] - sent
                plan["bag_complete"] = bool(closed.get("bag_complete"))
                print(f"bag closed {plan['bag_closed_s']:.2f} s after the call "
                      f"({'complete' if plan['bag_complete'] else 'INCOMPLETE'}), report "
                      f"{plan['report_closed_s']:.2f} s after it")
        if options.json:
            options.json.parent.mkdir(parents=True, exist_ok=True)
            options.json.write_text(json.dumps(plan, indent=2))
            print(f"wrote {options.json}")
        return 0 if response.success else 130 if cancelled else 1
    except TimeoutError as error:
        print(f"plan_client: {error}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    raise SystemExit(main())
