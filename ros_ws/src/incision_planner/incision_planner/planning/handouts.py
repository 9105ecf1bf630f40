"""Which worker was given which candidate of which plan, as the jobs topic tells a reader other than the planner
(the scorer): a result counts only from a worker the planner handed that candidate's job to (no ROS in here)."""

from __future__ import annotations

from collections import OrderedDict


class Handouts:
    """The jobs heard of, for the last ``keep_plans`` plans (least recently handed out dropped first).

    Not thread-safe: the caller holds its own lock.
    """

    def __init__(self, keep_plans: int) -> None:
        if keep_plans < 1:
            raise ValueError(f"keep_plans: must be >= 1, got {keep_plans}")
        self.keep_plans = keep_plans
        self._plans: OrderedDict[str, dict[int, set[str]]] = OrderedDict()

    def hand(self, plan_id: str, candidate_id: int, worker: str) -> None:
        """A job of ``plan_id`` for ``candidate_id`` went to ``worker``."""
        self._plans.setdefault(plan_id, {}).setdefault(candidate_id, set()).add(worker)
        self._plans.move_to_end(plan_id)
        while len(self._plans) > self.keep_plans:
            self._plans.popitem(last=False)

    def given(self, plan_id: str, candidate_id: int, worker: str) -> bool | None:
        """True: the candidate's job was handed to ``worker``; False: only to others; None: no job of that
        candidate heard of (not yet, or missed: a reader started after it went out)."""
        workers = self._plans.get(plan_id, {}).get(candidate_id)
        return None if workers is None else worker in workers
