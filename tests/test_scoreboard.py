"""planning/scoreboard.py: the running optimum and the rows handed out, without ROS."""

from __future__ import annotations

import math

import numpy as np

from incision_planner.core.metrics import CostTerms, CostWeights, StepSets
from incision_planner.core.model import CandidateRecord, Outcome
from incision_planner.core.search import rank
from incision_planner.planning.scoreboard import ScoreBoard

ONE_STEP = StepSets(np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1), np.ones(1))


def record(k: int, f: float | None) -> CandidateRecord:
    """Candidate ``k`` with cost F = ``f`` (None: excluded)."""
    cost = None if f is None else CostTerms(f=f, terms={"F_f": f}, kappa_max=1.0, kappa_mean=1.0)
    outcome = Outcome.FEASIBLE if f is not None else Outcome.VIOLATES_FORBIDDEN_REGION
    return CandidateRecord(candidate_id=k, index=(k, 0), point=np.zeros(3), outcome=outcome, reason_text="",
                           cost=cost, sets=ONE_STEP, max_rcm_error_m=0.0, max_tip_error_m=0.0,
                           min_forbidden_distance_m=0.0, steps_done=1, elapsed_s=0.0)


def board() -> ScoreBoard[int]:
    return ScoreBoard(CostWeights(), lambda r: r.candidate_id * 10)


def test_the_optimum_is_the_least_f_and_the_lowest_id_on_a_tie_whatever_the_order() -> None:
    fs = {0: 3.0, 1: None, 2: 2.0, 3: math.nan, 4: 2.0, 5: math.inf, 6: 2.5}
    for order in ([0, 1, 2, 3, 4, 5, 6], [6, 5, 4, 3, 2, 1, 0], [4, 0, 6, 2, 1, 5, 3]):
        b = board()
        for k in order:
            b.add(record(k, fs[k]))
        assert b.optimum == 2  # F = 2.0 at 2 and 4: the lower id
        records = b.records()
        assert [r.candidate_id for r in records] == list(range(7))
        assert records[rank(records)].candidate_id == 2  # as core's rank over the records in candidate order


def test_no_feasible_candidate_no_optimum() -> None:
    b = board()
    assert b.optimum == -1
    b.add(record(0, None))
    b.add(record(1, math.nan))
    assert b.optimum == -1


def test_new_rows_are_those_since_the_last_look_and_rows_are_all_in_order() -> None:
    b = board()
    b.add(record(3, 1.0))
    b.add(record(1, 1.0))
    assert b.new_rows() == [30, 10]
    assert b.new_rows() == []
    b.add(record(2, 1.0))
    b.add(record(2, 0.5))  # a candidate held already is ignored
    assert len(b) == 3 and b.optimum == 1
    assert b.rows() == [10, 20, 30]
    assert b.new_rows() == []  # rows() handed the new one out too
