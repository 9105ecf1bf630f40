"""How every node of the package runs: the ros2/demos pattern, in one place, with an orderly stop.

SIGINT and SIGTERM only ask for the stop (:func:`stop_requested`): the executor finishes the callback under
way and stops, the node closes what it owns (its threads, children, bags), is destroyed, and only then is the
context shut down, so no callback ever publishes or takes on a context that is gone.
"""

from __future__ import annotations

import faulthandler
import math
import signal
import sys
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from types import FrameType
from typing import Any, TypeVar

import rclpy
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.impl.rcutils_logger import RcutilsLogger
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.signals import SignalHandlerOptions

from .params import ParameterError

NodeT = TypeVar("NodeT", bound=Node)

#: how often (s) a spinning executor looks at the stop flag (a Python signal handler runs only between
#: bytecodes, never inside the executor's wait)
STOP_POLL_S = 0.1
#: a stop that takes longer than this (s) writes every thread's stack to stderr (the node's log): what a
#: supervisor's SIGKILL after its grace period would otherwise leave unexplained. The process goes on.
STOP_STACKS_AFTER_S = 5.0
_stop = threading.Event()


def _request_stop(signum: int, frame: FrameType | None) -> None:
    _stop.set()


def stop_requested() -> bool:
    """True once SIGINT or SIGTERM asked this process to stop (after :func:`init`)."""
    return _stop.is_set()


def init(args: list[str] | None) -> None:
    """``rclpy.init`` without rclpy's signal handlers (they shut the context down under running callbacks):
    SIGINT and SIGTERM set the stop flag instead. A repeated signal changes nothing (SIGKILL still works)."""
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, _request_stop)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)


def publish_if_up(node: Node, publisher: Publisher, msg: Any) -> bool:
    """Publish ``msg`` unless ``node``'s context is shut down (or shuts down meanwhile); False if not sent."""
    if not node.context.ok():
        return False
    try:
        publisher.publish(msg)
    except (_rclpy.RCLError, InvalidHandle):
        if node.context.ok():
            raise
        return False
    return True


def spin_node(args: list[str] | None, make_node: Callable[[], NodeT], threads: int = 1,
              before_destroy: Callable[[NodeT], None] | None = None) -> None:
    """:func:`init`, build the node, spin it (``threads`` > 1: a multi-threaded executor) until SIGINT, SIGTERM
    or shutdown; then stop the executor and wait for its callbacks, ``before_destroy(node)``, destroy the node
    and shut rclpy down. A bad parameter value (:class:`.params.ParameterError`) exits 2 with one line on
    stderr."""
    init(args)
    node: NodeT | None = None
    executor: SingleThreadedExecutor | MultiThreadedExecutor | None = None
    try:
        try:
            node = make_node()
        except ParameterError as error:  # a bad parameter value: one line, no traceback
            print(f"error: {error}", file=sys.stderr)
            raise SystemExit(2) from None
        executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 else SingleThreadedExecutor()
        executor.add_node(node)
        while not _stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=STOP_POLL_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # not cancelled: a stop that hangs after this function (in the interpreter's exit) is shown as well
        faulthandler.dump_traceback_later(STOP_STACKS_AFTER_S, exit=False)
        if executor is not None:
            # callbacks handed to the thread pool may still run: let them finish before the node they use is
            # destroyed (rclpy's MultiThreadedExecutor does not wait for them), then stop the executor
            pool = getattr(executor, "_executor", None)
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
            executor.shutdown(timeout_sec=0)
        if node is not None:
            if before_destroy is not None:
                before_destroy(node)
            node.destroy_node()
        rclpy.try_shutdown()


def log_at(logger: RcutilsLogger, level: str, text: str) -> None:
    """``text`` at ``level`` ("debug", "info", "warning", "error"). rclpy fixes a call line's severity at its
    first call (a second severity from the same line raises ValueError), so each severity has its own line."""
    if level == "debug":
        logger.debug(text)
    elif level == "info":
        logger.info(text)
    elif level == "warning":
        logger.warning(text)
    else:
        logger.error(text)


class ProgressLog:
    """Streams of progress lines (one per result or per job; a stream per plan) at INFO at most every
    ``period_s`` per stream, and always a stream's final line; the others at DEBUG
    (``--ros-args --log-level debug`` shows every one).

    Why: rclpy's logger costs milliseconds of CPU per line it writes, as much as a short rollout, and almost
    nothing for a line below its level (the figures: doc/design.md, Measurements).
    """

    _STREAMS = 64  # streams remembered (a cancelled plan's never sees its final line)

    def __init__(self, period_s: float = 2.0) -> None:
        self.period_s = period_s
        self._streams: OrderedDict[str, tuple[float, int]] = OrderedDict()  # key -> (last INFO time, skipped)
        self._lock = threading.Lock()  # callbacks of a multi-threaded executor may log at once

    def log(self, logger: RcutilsLogger, text: str, key: str = "", final: bool = False,
            now: float | None = None) -> bool:
        """Write ``text`` of stream ``key`` at INFO if ``final`` or ``period_s`` (monotonic s) have passed since
        the stream's last INFO line (returns True), else at DEBUG. An INFO line after skipped ones says how
        many it stands for."""
        now = time.monotonic() if now is None else now
        with self._lock:
            last, skipped = self._streams.pop(key, (-math.inf, 0))
            written = final or now - last >= self.period_s
            if not final:
                self._streams[key] = (now, 0) if written else (last, skipped + 1)
            while len(self._streams) > self._STREAMS:
                self._streams.popitem(last=False)
        if written:
            logger.info(text if not skipped else f"{text} (and {skipped} more since the last line)")
        else:
            logger.debug(text)
        return written
