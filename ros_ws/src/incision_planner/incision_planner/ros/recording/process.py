"""The planner's side of its recorder: the recorder node's process, started and stopped with the planner.

The planner asks that process (:mod:`.node`, node ``<planner>_recorder``) to open and close its plans' bags
through the service :func:`recorder_service` names (incision_msgs_py/srv/RecordPlan).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys

from ...bag.writer import UNBOUNDED, BagLimits
from ..security import enclave_path

#: The recorder node's module, run as ``python -m`` in the child process.
NODE_MODULE = f"{__package__}.node"


def recorder_service(planner_name: str) -> str:
    """The record service of the planner's recorder (its node is ``<planner>_recorder``)."""
    return f"/{planner_name}_recorder/record"


class RecorderProcess:
    """The planner's recorder, a child process: stopped with the planner (SIGTERM, then SIGKILL), and killed by
    the kernel if the planner dies (PR_SET_PDEATHSIG), so a killed planner leaves a bag torn as it was.

    Parameters
    ----------
    planner_name : the planner's node name (the recorder is ``<planner_name>_recorder``).
    write_report : the recorder draws each plan's report.   limits : every bag's disk bounds.
    """

    def __init__(self, planner_name: str, write_report: bool, limits: BagLimits = UNBOUNDED) -> None:
        self.node_name = f"{planner_name}_recorder"
        self.popen = subprocess.Popen(
            [sys.executable, "-m", NODE_MODULE, "--ros-args", "-r", f"__node:={self.node_name}",
             "-p", f"write_report:={'true' if write_report else 'false'}",
             "-p", f"max_bag_bytes:={limits.max_bytes}", "-p", f"min_free_bytes:={limits.min_free_bytes}",
             *_enclave_args()],
            preexec_fn=_die_with_parent, env=os.environ.copy())

    def close_all(self, timeout_s: float = 60.0) -> None:
        """Stop the recorder: it closes the bags still open and finishes the reports being drawn. SIGTERM, not
        SIGINT: a recorder still starting (no bag open yet) ends at once, without a KeyboardInterrupt traceback."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()


def _enclave_args() -> list[str]:
    """``--enclave`` of the recorder's own SROS2 identity when the planner runs secured (its environment, which
    the child inherits, says so): the recorder's permissions are not the planner's (ros/security.py)."""
    if os.environ.get("ROS_SECURITY_ENABLE", "").lower() != "true":
        return []
    return ["--enclave", enclave_path("recorder")]


def _die_with_parent() -> None:
    import ctypes

    pr_set_pdeathsig = 1
    ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)
