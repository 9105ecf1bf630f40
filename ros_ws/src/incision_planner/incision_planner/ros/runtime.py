"""How every node of the package runs: the ros2/demos pattern, in one place."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node

NodeT = TypeVar("NodeT", bound=Node)


def spin_node(args: list[str] | None, make_node: Callable[[], NodeT], threads: int = 1,
              before_destroy: Callable[[NodeT], None] | None = None) -> None:
    """``rclpy.init``, build the node, spin it (``threads`` > 1: a multi-threaded executor) until Ctrl-C or
    shutdown, then ``before_destroy(node)``, destroy it and shut rclpy down."""
    rclpy.init(args=args)
    node: NodeT | None = None
    executor: SingleThreadedExecutor | MultiThreadedExecutor | None = None
    try:
        node = make_node()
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
