"""ros/runtime.ProgressLog: per-result progress lines at INFO at most once per period per plan, always the final
one, the rest at DEBUG; with rclpy's own logger (its INFO lines cost ~6 ms of CPU each, so a line per candidate
was a cost of the plan)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest
from rclpy.logging import get_logger

from incision_planner.ros.runtime import ProgressLog


def test_info_at_most_once_per_period_per_stream_and_always_the_final_line() -> None:
    log, logger = ProgressLog(period_s=2.0), get_logger("progress_log_test")
    assert log.log(logger, "plan a: 1/5", "a", now=10.0)  # a stream's first line
    assert not log.log(logger, "plan a: 2/5", "a", now=11.0)  # 1 s after it: DEBUG
    assert log.log(logger, "plan b: 1/3", "b", now=11.5)  # another plan's stream is its own
    assert not log.log(logger, "plan a: 3/5", "a", now=11.99)
    assert log.log(logger, "plan a: 4/5", "a", now=12.0)  # the period has passed
    assert log.log(logger, "plan a: 5/5", "a", final=True, now=12.1)  # the final line, whatever the time
    assert log.log(logger, "plan a: 1/5", "a", now=12.2)  # a final line ends the stream: a new one starts
    assert not log.log(logger, "plan b: 2/3", "b", now=12.3)


def test_streams_are_bounded() -> None:
    log, logger = ProgressLog(period_s=100.0), get_logger("progress_log_test")
    for k in range(ProgressLog._STREAMS + 1):
        assert log.log(logger, f"plan {k}: 1/2", str(k), now=0.0)
    assert log.log(logger, "plan 0: 2/2", "0", now=1.0)  # the oldest stream was forgotten: INFO again
    assert not log.log(logger, f"plan {ProgressLog._STREAMS}: 2/2", str(ProgressLog._STREAMS), now=1.0)


@pytest.mark.graph
def test_the_written_lines_say_how_many_they_stand_for() -> None:
    """The real rcutils output of a process: INFO lines only at the default level, the count of the skipped."""
    script = textwrap.dedent("""
        from rclpy.logging import get_logger
        from incision_planner.ros.runtime import ProgressLog
        log, logger = ProgressLog(period_s=2.0), get_logger("progress")
        for k, now in enumerate([0.0, 0.5, 1.0, 2.5, 3.0]):
            log.log(logger, f"plan p: {k + 1}/6", "p", now=now)
        log.log(logger, "plan p: 6/6", "p", final=True, now=3.1)
    """)
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, check=True)
    lines = [line.split("]: ", 1)[1] for line in (run.stdout + run.stderr).splitlines() if "[progress]" in line]
    assert lines == ["plan p: 1/6", "plan p: 4/6 (and 2 more since the last line)",
                     "plan p: 6/6 (and 1 more since the last line)"]
    assert all("[INFO]" in line for line in (run.stdout + run.stderr).splitlines() if "[progress]" in line)
