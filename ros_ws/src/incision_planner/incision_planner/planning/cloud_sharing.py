"""Which plan scene carries the forbidden cloud: an unchanged cloud goes on the wire once (no ROS in here).

The plan-scene topic keeps its last ``depth`` messages for subscribers that join late (transient local), and
each message is a serialized copy: with a 5-million-point forbidden cloud (120 MB as float64) sent with every
plan, the planner's topic history alone grew by one cloud per call (issue 13, defect 8). So a plan scene whose
forbidden cloud equals the one of an earlier plan scene carries no cloud and names that plan instead
(PlanScene ``forbidden_from``), as long as the carrier is still in the topic's history: at most ``depth - 1``
messages back. Then the history holds one copy of an unchanged cloud, and a worker that joins late is sent the
carrier before any plan scene that names it (the history is delivered in order).
"""

from __future__ import annotations

import numpy as np

__all__ = ["CloudSharing"]


class CloudSharing:
    """The planner's record of the plan scenes it published and which of them carried the forbidden cloud.

    Not thread-safe: the caller decides and publishes each plan scene under one lock, so that the order of
    :meth:`source_for` calls is the order on the wire.

    Parameters
    ----------
    depth : the plan-scene topic's history depth (>= 1; 1 means every plan scene carries its cloud).
    """

    def __init__(self, depth: int) -> None:
        if depth < 1:
            raise ValueError(f"depth: must be >= 1, got {depth}")
        self.depth = depth
        self._carrier = ""  # plan id of the last plan scene that carried its cloud
        self._cloud: np.ndarray | None = None  # that cloud (M, 3) m
        self._since = 0  # plan scenes published since the carrier (the carrier excluded)

    def source_for(self, plan_id: str, forbidden: np.ndarray) -> str:
        """Decide for the plan scene of ``plan_id`` about to be published with ``forbidden`` (M, 3) m, and count
        it as published: ``""`` to send the cloud with it, else the plan id of the earlier plan scene that carries
        the same cloud."""
        cloud = self._cloud
        same = cloud is not None and (forbidden is cloud or (
            forbidden.shape == cloud.shape and bool(np.array_equal(forbidden, cloud))))
        if same and self._since + 1 < self.depth:
            self._since += 1
            return self._carrier
        self._carrier, self._cloud, self._since = plan_id, forbidden, 0
        return ""
