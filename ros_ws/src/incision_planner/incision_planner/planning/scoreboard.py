"""One plan's ranking as its results come in, without ROS: the scorer's work per result does not grow with the plan.

Each result is scored once per set of weights and the optimum is kept as they come (least F, the lowest
candidate id on a tie: :func:`..core.search.rank` over the records in candidate order). A row (the caller's
message entry of a record) is built once; the rows scored since the last look are handed out on their own, so
an interim ranking costs what is new, and the full list is built only for a final one.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Generic, TypeVar

from ..core.metrics import CostWeights
from ..core.model import CandidateRecord

RowT = TypeVar("RowT")

__all__ = ["ScoreBoard"]


class ScoreBoard(Generic[RowT]):
    """The scored candidates of one plan, scored with ``weights``; ``row(record)`` makes a record's row.

    Not thread-safe: the caller holds its own lock.
    """

    def __init__(self, weights: CostWeights, row: Callable[[CandidateRecord], RowT]) -> None:
        self.weights = weights
        self._row = row
        self._records: dict[int, CandidateRecord] = {}
        self._rows: dict[int, RowT] = {}
        self._new: list[int] = []  # candidate ids scored since the last new_rows() / rows()
        self._best: int | None = None  # the optimum's candidate id
        self._best_f = math.inf

    def __len__(self) -> int:
        return len(self._records)

    def __contains__(self, candidate_id: int) -> bool:
        return candidate_id in self._records

    def add(self, record: CandidateRecord) -> None:
        """A candidate's record (scored with :attr:`weights`); a candidate already held is ignored."""
        k = record.candidate_id
        if k in self._records:
            return
        self._records[k] = record
        self._new.append(k)
        f = record.cost.f if record.cost is not None else math.nan
        if math.isfinite(f) and (f < self._best_f or (f == self._best_f and self._best is not None and k < self._best)):
            self._best, self._best_f = k, f

    @property
    def optimum(self) -> int:
        """The optimum's candidate id; -1 when no candidate held is feasible."""
        return -1 if self._best is None else self._best

    def new_rows(self) -> list[RowT]:
        """The rows of the candidates scored since the last call (or :meth:`rows`), in the order they came."""
        new, self._new = self._new, []
        return [self._row_of(k) for k in new]

    def rows(self) -> list[RowT]:
        """Every row, in candidate order (the new ones are handed out with them)."""
        self._new = []
        return [self._row_of(k) for k in sorted(self._records)]

    def records(self) -> list[CandidateRecord]:
        """Every record, in candidate order."""
        return [self._records[k] for k in sorted(self._records)]

    def _row_of(self, k: int) -> RowT:
        row = self._rows.get(k)
        if row is None:
            row = self._rows[k] = self._row(self._records[k])
        return row
