"""How every node of the package runs: the ros2/demos pattern, in one place."""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import TypeVar

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.impl.rcutils_logger import RcutilsLogger
from rclpy.node import Node

from .params import ParameterError

NodeT = TypeVar("NodeT", bound=Node)


def spin_node(args: list[str] | None, make_node: Callable[[], NodeT], threads: int = 1,
              before_destroy: Callable[[NodeT], None] | None = None) -> None:
    """``rclpy.init``, build the node, spin it (``threads`` > 1: a multi-threaded executor) until Ctrl-C or
    shutdown, then ``before_destroy(node)``, destroy it and shut rclpy down. A bad parameter value
    (:class:`.params.ParameterError`) exits 2 with one line on stderr."""
    rclpy.init(args=args)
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
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if executor is not None:
            # spin() has returned, but callbacks it handed to its thread pool may still run: let them finish
            # before the node they use is destroyed (rclpy's MultiThreadedExecutor does not wait for them)
            pool = getattr(executor, "_executor", None)
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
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
