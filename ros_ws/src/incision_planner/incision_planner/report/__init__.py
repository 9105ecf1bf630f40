"""Plan reports: cost heat maps (paper Fig. 5), the scene with the tool's trace (Fig. 3), report.md.

ROS-free: numpy, matplotlib (Agg canvas) and the core. Entry point: :func:`write_report`.
"""

from __future__ import annotations

from .report import ReportFiles, format_markdown, write_report
from .trace import Trace, optimal_trace, trace_from_joint_positions

__all__ = ["ReportFiles", "Trace", "format_markdown", "optimal_trace", "trace_from_joint_positions", "write_report"]
