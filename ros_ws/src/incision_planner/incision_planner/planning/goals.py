"""A plan call its caller may cancel (the PlanIncision action's goal), without ROS.

A goal goes through the planner's stages: waiting in line for a slot, then its plan running. Each stage binds
how it is stopped (leave the line; :meth:`..session.Session.cancel` the plan); a cancel, whenever it comes
(even before the first stage is bound), stops the goal in the stage it is in, once. A ROS service cannot tell
that its caller left; an action's client can be watched (:func:`client_left`).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Set


class Cancellation:
    """The cancel of one plan call. Thread-safe: the cancel comes from the node's watch, the stages from the call.

    Parameters
    ----------
    on_waiting : ``on_waiting(place)`` when the call waits in line for a slot (``place`` >= 1).
    """

    def __init__(self, on_waiting: Callable[[int], None] = lambda place: None) -> None:
        self._on_waiting = on_waiting
        self._lock = threading.Lock()
        self._stop: Callable[[str], bool] | None = None
        self.plan_id = ""  # the call's plan, once it has a name
        self.reason = ""  # why it was cancelled ("" while it is not)
        self.stopped = False  # the cancel stopped the call (False: it came after the plan had ended)

    def waiting(self, place: int, stop: Callable[[str], bool]) -> None:
        """The call waits in line at ``place``; ``stop(why)`` takes it out of the line (False: too late)."""
        self._on_waiting(place)
        self.bind(stop)

    def bind(self, stop: Callable[[str], bool]) -> None:
        """The stage the call is in now is stopped by ``stop(why)`` (True when it stopped it); called at once when
        the call is cancelled already."""
        with self._lock:
            self._stop = stop
            why = self.reason
        if why:
            self.stopped = stop(why) or self.stopped

    def cancel(self, why: str) -> bool:
        """Cancel the call (``why``: e.g. "its client cancelled it"). False when it was cancelled before."""
        with self._lock:
            if self.reason:
                return False
            self.reason, stop = why, self._stop
        if stop is not None:
            self.stopped = stop(why) or self.stopped
        return True


def client_left(at_accept: Set[str], seen: Set[str]) -> bool:
    """Whether the client that sent a goal has left the graph: every client seen when the goal was accepted
    (``at_accept``, endpoint ids) is gone from ``seen`` now. One of them sent it; with several, the goal is kept
    while any of them is left (never cancelled for another client's leaving). Unknown (empty) at acceptance
    (discovery had not seen it yet): not left."""
    return bool(at_accept) and not (at_accept & seen)


def eta_s(done: int, total: int, elapsed_s: float) -> float:
    """Seconds left for ``total - done`` rollouts at the rate of the ``done`` in ``elapsed_s``; -1 before any."""
    if done <= 0 or not math.isfinite(elapsed_s):
        return -1.0
    return max(total - done, 0) * elapsed_s / done


__all__ = ["Cancellation", "client_left", "eta_s"]
