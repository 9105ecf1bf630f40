"""``replay``: a node that replays a rosbag2-layout MCAP bag onto ROS 2 topics.

    replay BAG [--rate R] [--topics T [T ...] | --scene] [--wait-subscribers N] [--wait-timeout S]
               [--loop] [--hold S] [--wait-scene S]

The recorded CDR bytes are published raw, in log-time order, at their recorded timing / ``--rate``, with their
recorded QoS; it waits for ``--wait-subscribers`` matched subscriptions per topic (at most ``--wait-timeout`` s),
``--hold`` keeps the publishers alive after the last message, ``--wait-scene`` until the planner's scene status
shows every scene message played (at most S s; else exit status 1 naming what it lacks). ``--scene`` plays only
the scene inputs under their
live names (a scene bag's ``/scene/*``, a plan bag's ``/incision_planner/input/scene/*``). A topic of the topic
table plays under its relative name in the replayer's namespace, whatever namespace it was recorded in
(``-r __ns:=/or2`` plays a root bag into ``/or2``); any other topic under its recorded name. QoS and timeline:
:mod:`incision_planner.bag.replay`.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.utilities import remove_ros_args

from ..bag.cdr import exact_cdr
from ..bag.errors import BagError, TypeNotFoundError, repair_command
from ..bag.reader import bag_info, message_class
from ..bag.replay import replay_qos, timeline
from ..bag.writer import TopicRecord
from .runtime import init, stop_requested
from .scene_status import InputKey, SceneStatusWatch, input_key
from .topics import SCENE_INPUTS, relative_of, scene_input_of

__all__ = ["BagReplayer", "ReplayOptions", "main", "parse_args", "qos_profile_for"]

_POLL_S = 0.02
_SCENE_INPUTS = frozenset(t.name for t in SCENE_INPUTS)


@dataclass(frozen=True)
class ReplayOptions:
    """Settings of a replay (see the module docstring)."""

    bag: Path
    rate: float = 1.0
    topics: tuple[str, ...] | None = None
    scene: bool = False
    wait_subscribers: int = 0
    wait_timeout_s: float = 10.0
    loop: bool = False
    hold_s: float = 0.0
    wait_scene_s: float | None = None  # hold until the planner's scene status shows the scene (None: don't)

    def __post_init__(self) -> None:
        if not self.rate > 0.0:
            raise ValueError(f"--rate must be > 0, got {self.rate}")
        if self.wait_subscribers < 0:
            raise ValueError(f"--wait-subscribers must be >= 0, got {self.wait_subscribers}")
        if self.wait_timeout_s < 0 or self.hold_s < 0 or (self.wait_scene_s or 0.0) < 0:
            raise ValueError("--wait-timeout, --hold and --wait-scene must be >= 0")


class SceneNotConfirmed(Exception):
    """The planner's scene status did not show the scene played (``--wait-scene``): what it lacks."""


def qos_profile_for(topic: TopicRecord) -> QoSProfile:
    """The rclpy QoS profile to offer when replaying ``topic`` (chosen by :func:`~..bag.replay.replay_qos`)."""
    spec = replay_qos(topic)
    reliability = (
        ReliabilityPolicy.BEST_EFFORT if spec.reliability == "best_effort" else ReliabilityPolicy.RELIABLE
    )
    durability = DurabilityPolicy.TRANSIENT_LOCAL if spec.is_latched else DurabilityPolicy.VOLATILE
    if spec.history == "keep_all":
        return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=reliability, durability=durability)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=spec.depth, reliability=reliability, durability=durability
    )


class BagReplayer(Node):
    """A node that publishes a bag's messages with their recorded timing.

    Parameters
    ----------
    options : ReplayOptions
        What to play and how.
    node_name : str
        ROS node name.

    Raises
    ------
    BagError
        If the bag cannot be read or contains none of the requested topics.
    """

    def __init__(self, options: ReplayOptions, node_name: str = "bag_replay", **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)  # type: ignore[arg-type]
        self.options = options
        info = bag_info(options.bag)
        if not info.complete:
            raise BagError(f"bag {options.bag} is incomplete (its writer was killed, or the file was cut); repair it "
                           f"with `{repair_command(options.bag)}` and replay {options.bag}_recovered")
        wanted = set(options.topics) if options.topics is not None else None
        if wanted is not None:
            missing = sorted(wanted - {t.name for t in info.topics})
            if missing:
                self.get_logger().warning(f"topics not in bag {options.bag}: {', '.join(missing)}")
        self.topics = {
            t.name: t for t in info.topics if (wanted is None or t.name in wanted) and t.message_count > 0
            and (not options.scene or scene_input_of(t.name) is not None)
        }
        if not self.topics:
            raise BagError(f"bag {options.bag} has no messages on the requested topics")
        self.publishers_by_topic: dict[str, Publisher] = {}  # by the bag's topic name
        self._live: dict[str, str] = {}  # the bag's topic name -> its live name (resolved) when a scene input
        for name, topic in list(self.topics.items()):
            try:
                cls = message_class(topic.type_name)
            except TypeNotFoundError as error:  # a plan bag's /tf where tf2_msgs is not installed: the rest plays
                self.get_logger().warning(f"{name} not played: {error}")
                del self.topics[name]
                continue
            live = (scene_input_of(name) if options.scene else relative_of(name)) or name  # see the docstring
            self.publishers_by_topic[name] = self.create_publisher(cls, live, qos_profile_for(topic))
            if live in _SCENE_INPUTS:
                self._live[name] = self.resolve_topic_name(live)
        if not self.topics:
            raise BagError(f"bag {options.bag}: no requested topic's message type is installed")
        self.published = 0
        self.scene_played: dict[str, InputKey] = {}  # live scene topic -> the key of its last message played
        self._scene_watch = SceneStatusWatch(self) if options.wait_scene_s is not None else None

    # ------------------------------------------------------------------
    def _ok(self) -> bool:
        return self.context.ok() and not stop_requested()  # SIGINT / SIGTERM: stop between two messages

    def _sleep_until(self, deadline: float) -> bool:
        """Sleep until ``deadline`` (monotonic); False if ROS shut down meanwhile."""
        while True:
            if not self._ok():
                return False
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return True
            time.sleep(min(remaining, 0.05))

    def wait_for_subscribers(self) -> bool:
        """Wait until each topic has ``wait_subscribers`` matched subscriptions; False on timeout."""
        needed = self.options.wait_subscribers
        if needed <= 0:
            return True
        deadline = time.monotonic() + self.options.wait_timeout_s
        while self._ok():
            short = {
                name: pub.get_subscription_count()
                for name, pub in self.publishers_by_topic.items()
                if pub.get_subscription_count() < needed
            }
            if not short:
                return True
            if time.monotonic() >= deadline:
                detail = ", ".join(f"{n} ({c}/{needed})" for n, c in sorted(short.items()))
                self.get_logger().warning(
                    f"wait for subscribers timed out after {self.options.wait_timeout_s:.1f} s: {detail}; "
                    "playing anyway"
                )
                return False
            time.sleep(_POLL_S)
        return False

    def play_once(self) -> int:
        """Publish every message once; returns how many were published."""
        count = 0
        start_wall: float | None = None
        for offset_s, topic, data in timeline(self.options.bag, list(self.topics), self.options.rate):
            if start_wall is None:
                start_wall = time.monotonic()
            if not self._sleep_until(start_wall + offset_s):
                break
            self.publishers_by_topic[topic].publish(data)
            count += 1
            if topic in self._live and self._scene_watch is not None:
                msg = deserialize_message(data, message_class(self.topics[topic].type_name))
                self.scene_played[self._live[topic]] = input_key(msg, exact_cdr(msg, data))
        self.published += count
        return count

    def run(self) -> int:
        """Wait for subscribers, play (repeatedly with ``loop``), hold; returns messages published."""
        self.wait_for_subscribers()
        while self._ok():
            n = self.play_once()
            self.get_logger().info(f"published {n} messages from {self.options.bag}")
            if not self.options.loop or n == 0:
                break
        if self.options.hold_s > 0:
            self._sleep_until(time.monotonic() + self.options.hold_s)
        self.wait_for_planner()
        return self.published

    def wait_for_planner(self) -> None:
        """With ``wait_scene_s``: keep the publishers until the planner's scene status shows every scene message
        played. Raises SceneNotConfirmed naming what it lacks after ``wait_scene_s``."""
        if self._scene_watch is None or not self.scene_played:
            return
        deadline = time.monotonic() + (self.options.wait_scene_s or 0.0)
        while self._ok():
            lacking = self._scene_watch.lacks(self.scene_played)
            if not lacking:
                self.get_logger().info(f"the planner holds the scene: {', '.join(sorted(self.scene_played))}")
                return
            if time.monotonic() >= deadline:
                raise SceneNotConfirmed(f"the planner did not report the scene within {self.options.wait_scene_s:g} "
                                        f"s: {'; '.join(lacking)}")
            rclpy.spin_once(self, timeout_sec=_POLL_S)


def parse_args(argv: Sequence[str]) -> ReplayOptions:
    """Parse command-line arguments (ROS arguments already removed, program name excluded)."""
    parser = argparse.ArgumentParser(prog="replay", description="Replay a rosbag2 MCAP bag.")
    parser.add_argument("bag", type=Path, help="bag directory or .mcap file")
    parser.add_argument("--rate", type=float, default=1.0, help="playback rate factor (default 1)")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--topics", nargs="+", default=None, metavar="TOPIC", help="only these topics")
    which.add_argument("--scene", action="store_true",
                       help="only the scene inputs, under their live names (/scene/*), from a scene or plan bag")
    parser.add_argument(
        "--wait-subscribers", type=int, default=0, metavar="N",
        help="wait until every topic has N matched subscribers before playing (default 0)",
    )
    parser.add_argument(
        "--wait-timeout", type=float, default=10.0, metavar="S",
        help="give up waiting for subscribers after S seconds and play anyway (default 10)",
    )
    parser.add_argument("--loop", action="store_true", help="play repeatedly until interrupted")
    parser.add_argument(
        "--hold", type=float, default=0.0, metavar="S",
        help="keep publishers alive S seconds after the last message (latched topics)",
    )
    parser.add_argument(
        "--wait-scene", type=float, default=None, metavar="S",
        help="after playing, keep the publishers until the planner's scene status shows the scene messages "
             "played (at most S s; then exit 1 naming what it lacks)",
    )
    ns = parser.parse_args(list(argv))
    try:
        return ReplayOptions(
            bag=ns.bag,
            rate=ns.rate,
            topics=tuple(ns.topics) if ns.topics else None,
            scene=ns.scene,
            wait_subscribers=ns.wait_subscribers,
            wait_timeout_s=ns.wait_timeout,
            loop=ns.loop,
            hold_s=ns.hold,
            wait_scene_s=ns.wait_scene,
        )
    except ValueError as exc:
        parser.error(str(exc))
        raise  # unreachable: parser.error exits


def main(args: list[str] | None = None) -> int:
    """Entry point: ``args`` is a full argv (program name first), default ``sys.argv``."""
    argv = list(sys.argv if args is None else args)
    options = parse_args(remove_ros_args(argv)[1:])
    init(argv)
    node: BagReplayer | None = None
    status = 0
    try:
        node = BagReplayer(options)
        node.run()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (BagError, SceneNotConfirmed) as exc:
        print(f"replay: {exc}", file=sys.stderr)
        status = 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())
