"""The planner's side of its recorder: the recorder node's process, started and stopped with the planner.

The planner asks that process (:mod:`.node`, node ``<planner>_recorder``) to open and close its plans' bags
through the service :func:`recorder_service` names (incision_msgs_py/srv/RecordPlan). The recorder runs in the
planner's namespace with the planner's remapping rules (:func:`inherited_remaps`), so its names are the planner's.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence

from ...bag.writer import UNBOUNDED, BagLimits
from ..security import enclave_path

#: The recorder node's module, run as ``python -m`` in the child process.
NODE_MODULE = f"{__package__}.node"


def recorder_service(planner_name: str) -> str:
    """The record service of the planner's recorder (its node is ``<planner>_recorder``), relative: it resolves
    in the planner's namespace, which is the recorder's."""
    return f"{planner_name}_recorder/record"


def inherited_remaps(argv: Sequence[str], planner_name: str) -> list[str]:
    """The remapping rules of the planner's command line (``-r``/``--remap`` inside ``--ros-args``) that its
    recorder takes over, as ``-r RULE`` arguments: every rule for all nodes and the planner's own
    (``planner:from:=to``, passed on without the node's name), but not ``__node`` / ``__ns`` (the recorder gets its
    own name, and its namespace explicitly)."""
    rules: list[str] = []
    in_ros_args = False
    words = list(argv)
    for k, word in enumerate(words):
        if word == "--ros-args":
            in_ros_args = True
        elif word == "--":
            in_ros_args = False
        elif in_ros_args and word in ("-r", "--remap") and k + 1 < len(words):
            rule = words[k + 1]
            node, _, own = rule.partition(":")
            if own and not node.startswith("__") and ":=" not in node and not own.startswith("="):
                if node != planner_name:
                    continue  # another node's rule
                rule = own
            if not rule.startswith(("__node:=", "__name:=", "__ns:=")):
                rules += ["-r", rule]
    return rules


def exit_reason(returncode: int) -> str:
    """A child's exit status in words: ``exited with status 1``, ``was killed by signal SIGKILL``."""
    if returncode < 0:
        try:
            return f"was killed by signal {signal.Signals(-returncode).name}"
        except ValueError:
            return f"was killed by signal {-returncode}"
    return f"exited with status {returncode}"


class RecorderProcess:
    """The planner's recorder, a child process: stopped with the planner (SIGTERM, then SIGKILL), and killed by
    the kernel if the planner dies (PR_SET_PDEATHSIG), so a killed planner leaves a bag torn as it was.

    Its exit is noticed at once (a thread of its own starts it and waits for it): ``on_exit(reason, restart)`` is
    called, and a recorder that had run for ``restart_after_s`` is started again (``restart``); one that dies
    sooner is left down until :meth:`ensure_running` asks for it (a recorded call).

    Parameters
    ----------
    planner_name : the planner's node name (the recorder is ``<planner_name>_recorder``).
    namespace : the planner's namespace, the recorder's too.
    write_report : the recorder draws each plan's report.   limits : every bag's disk bounds.
    argv : the planner's command line, whose remapping rules the recorder takes over (:func:`inherited_remaps`).
    on_exit : called (from that thread) with why the recorder ended and whether it is started again, when it ends
        unasked.
    """

    def __init__(self, planner_name: str, write_report: bool, limits: BagLimits = UNBOUNDED, namespace: str = "/",
                 argv: Sequence[str] = (), on_exit: Callable[[str, bool], None] = lambda reason, restart: None,
                 restart_after_s: float = 2.0) -> None:
        self.node_name = f"{planner_name}_recorder"
        self.namespace = namespace
        self._command = [
            sys.executable, "-m", NODE_MODULE, "--ros-args", "-r", f"__node:={self.node_name}",
            "-r", f"__ns:={namespace}", *inherited_remaps(argv, planner_name),
            "-p", f"write_report:={'true' if write_report else 'false'}",
            "-p", f"max_bag_bytes:={limits.max_bytes}", "-p", f"min_free_bytes:={limits.min_free_bytes}",
            *_enclave_args(namespace)]
        self._on_exit, self._restart_after_s = on_exit, restart_after_s
        self._lock = threading.Condition()
        self._closing = False
        self._wanted = False  # a recorder that died soon after its start is wanted again (ensure_running)
        self.last_exit = ""  # why the last recorder process ended ("" while none has)
        self.popen: subprocess.Popen[bytes] | None = None
        threading.Thread(target=self._supervise, name="recorder", daemon=True).start()
        with self._lock:
            self._lock.wait_for(lambda: self.popen is not None)

    def _supervise(self) -> None:
        """Start the recorder and wait for its exit, again and again: one thread for the planner's life, since
        the child's PR_SET_PDEATHSIG fires when the *thread* that started it ends."""
        while True:
            with self._lock:
                if self._closing:
                    return
                popen = subprocess.Popen(self._command, preexec_fn=_die_with_parent, env=os.environ.copy())
                self.popen, self._wanted = popen, False
                self._lock.notify_all()
            started = time.monotonic()
            returncode = popen.wait()
            with self._lock:
                if self._closing:
                    return
                self.last_exit = reason = f"the recorder ({self.node_name}) {exit_reason(returncode)}"
            restart = time.monotonic() - started >= self._restart_after_s  # else it cannot even start: when needed
            self._on_exit(reason, restart)
            if not restart:
                with self._lock:
                    self._lock.wait_for(lambda: self._wanted or self._closing)

    def running(self) -> bool:
        """Whether the recorder's process is up (it may still be starting)."""
        return self.popen is not None and self.popen.poll() is None

    def ensure_running(self, timeout_s: float = 5.0) -> bool:
        """Have the recorder started again if it is down (one that died soon after its start); whether it runs."""
        with self._lock:
            if not self._closing and not self.running():
                self._wanted = True
                self._lock.notify_all()
            return self._lock.wait_for(lambda: self.running() or self._closing, timeout=timeout_s) and self.running()

    def wait_running(self, timeout_s: float) -> bool:
        """Whether the recorder runs within ``timeout_s`` (restarted on its own after an exit), without asking."""
        with self._lock:
            return self._lock.wait_for(self.running, timeout=timeout_s)

    def close_all(self, timeout_s: float = 60.0) -> None:
        """Stop the recorder: it closes the bags still open and finishes the reports being drawn. SIGTERM, not
        SIGINT: a recorder still starting (no bag open yet) ends at once, without a KeyboardInterrupt traceback."""
        with self._lock:
            self._closing = True
            self._lock.notify_all()
        if self.popen is not None and self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()


def _enclave_args(namespace: str) -> list[str]:
    """``--enclave`` of the recorder's own SROS2 identity when the planner runs secured (its environment, which
    the child inherits, says so): the recorder's permissions are not the planner's (ros/security.py)."""
    if os.environ.get("ROS_SECURITY_ENABLE", "").lower() != "true":
        return []
    return ["--enclave", enclave_path("recorder", namespace)]


def _die_with_parent() -> None:
    import ctypes

    pr_set_pdeathsig = 1
    ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)
