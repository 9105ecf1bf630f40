"""A recorded plan's report (heat maps, 3-D trace, report.md), drawn by the recorder next to the plan's bag from
the plan's recorded scene, result and the optimum's joint trajectory."""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import numpy as np
from incision_msgs_py.msg import PlanResult
from rclpy.impl.rcutils_logger import RcutilsLogger

from ...core.chain import ToolChain
from ...core.model import Scene
from ..messages import plan_json_from_scores


class Trajectory(NamedTuple):
    """The optimum's joint trajectory as its worker published it (for the plan's report): times (K,) s from the
    path's start; positions (K, n + m) rad."""

    times: np.ndarray
    positions: np.ndarray


def write_plan_report(result: PlanResult, scene: Scene, chain: ToolChain, trajectory: Trajectory | None,
                      out_dir: Path, logger: RcutilsLogger) -> str:
    """The plan report next to its bag, with the tool's trace from the optimum's joint trajectory as its
    worker published it. Returns "" or, when it failed (also logged), why."""
    try:
        from ...report import write_report  # matplotlib: loaded only when a report is drawn
        from ...report.trace import trace_from_joint_positions

        plan_json = plan_json_from_scores(result.candidates, result.optimal_candidate_id if result.success
                                          else None, json.loads(result.settings_json), result.planning_time_s)
        trace = None
        if trajectory is not None and len(trajectory.times):
            trace = trace_from_joint_positions(chain, scene.candidates.points[result.optimal_candidate_id],
                                               trajectory.times, trajectory.positions)
        files = write_report(plan_json, scene, out_dir, trace=trace, resimulate=False)
        logger.info(f"plan {result.plan_id}: report in {files.report_md.parent}")
        return ""
    except (OSError, ValueError) as error:
        logger.error(f"plan {result.plan_id}: report not written: {error}")
        return f"report not written: {error}"
